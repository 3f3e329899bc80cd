"""The expert success table: every task's scripted expert run through the shared episode logic
(episode.loop.EpisodeRunner over episode.sim_env.SimEnv: the sim World, its cameras, fusion
and the real control.Executor in one process), over many seeds, beside a non-learning baseline.

    rvt-ros bench experts --seeds 50                             # all tasks; bench_output/experts.json
    python -m rvt_ros.learning.experts --tasks open_drawer --seeds 10

Per episode: (task, variation = seed % num_variations, seed); ExpertDecider plans the keyframes
from the true state of the first observation and sends one per step, each decided at a fresh
observation as a policy's would be. The episode ends as EpisodeRunner ends it: success right after
a step, an executor failure, or the expert out of keyframes (a failure).

Baseline "replay": the same scene, but the keyframes are the expert's for another seed of the same
task and variation (another layout, the same goal) - what a policy that memorised one
demonstration and ignored its observations would do.
"""
from __future__ import annotations

import sys
import time
from dataclasses import dataclass, field

import numpy as np
import pybullet as pb

from rvt_ros.core.limits import MAX_STEPS
from rvt_ros.episode.deciders import ExpertDecider, ReplayDecider
from rvt_ros.episode.loop import EpisodeRunner
from rvt_ros.episode.sim_env import SimEnvConfig, make_env
from rvt_ros.report import BenchConfig, parse_bench, print_table, write_json
from rvt_ros.sim import tasks


@dataclass
class EpisodeOutcome:
    task: str
    variation: int
    seed: int
    success: bool
    keyframes: int
    failed_actions: int
    sim_s: float
    wall_s: float
    reason: str = ""
    failures: list = field(default_factory=list)


def expert_keyframes(task: str, variation: int, seed: int) -> list:
    """The expert's keyframes for (task, variation, seed), planned from the freshly built scene."""

    client = pb.connect(pb.DIRECT)
    try:
        scene = tasks.build_task(client, task, variation, seed)
        return tasks.get_task(task).expert(scene, tasks.read_state(client, scene))
    finally:
        pb.disconnect(client)


def run_episode(task: str, variation: int, seed: int, replay_seed: int | None = None, env=None) -> EpisodeOutcome:
    """One episode of `task` (variation, seed) with the expert (or, with replay_seed, the replay
    baseline of that seed's expert keyframes). env: a SimEnv to reuse (reset here), else a new one."""
    wall0 = time.perf_counter()
    own = env is None
    if own:
        env = make_env(task, variation, seed)
    else:
        env.reset(task, variation, seed)
    try:
        decider = ExpertDecider() if replay_seed is None else ReplayDecider(expert_keyframes(task, variation, replay_seed))
        t0 = env.time_s
        r = EpisodeRunner(env, decider, max_steps=MAX_STEPS).run()
        failures = [f"{s.step} {s.action.get('name', '')}: {s.result.get('reason', '')}"
                    for s in r.steps if s.result is not None and s.result.get("state") != "succeeded"]
        return EpisodeOutcome(task, variation, seed, bool(r.success), len(r.steps), len(failures), env.time_s - t0,
                              time.perf_counter() - wall0, r.reason, failures)
    finally:
        if own:
            env.close()


def table(task_names, seeds: int, first_seed: int = 0, baseline: bool = True, log=print, cameras=None,
          size: int | None = None, baseline_every: int = 1) -> list[dict]:
    """Rows {task, variations, episodes, expert_success, replay_success, ...} over `seeds` seeds each;
    the baseline runs on every `baseline_every`-th of them (replay_episodes says how many)."""
    config = SimEnvConfig()  # generate's and eval's cameras and size, unless given
    if cameras:
        config.cameras = tuple(cameras)
    if size:
        config.width = config.height = int(size)
    env = make_env(task_names[0], 0, first_seed, config)
    rows = []
    for name in task_names:
        n_var = tasks.get_task(name).num_variations()
        ok = ok_base = n_base = failed = 0
        keyframes, wall = [], 0.0
        failures = []
        for s in range(first_seed, first_seed + seeds):
            r = run_episode(name, s % n_var, s, env=env)
            ok += r.success
            failed += r.failed_actions
            keyframes.append(r.keyframes)
            wall += r.wall_s
            if not r.success:
                failures.append({"seed": r.seed, "variation": r.variation, "reason": r.reason, "failures": r.failures})
            msg = f"{name} seed {s} var {r.variation}: expert {'ok' if r.success else 'FAIL'}"
            if baseline and (s - first_seed) % max(1, baseline_every) == 0:
                # Another seed of the same variation: its layout differs, its goal does not.
                other = s + n_var * (1 + (s * 7919) % 5)
                b = run_episode(name, s % n_var, s, replay_seed=other, env=env)
                ok_base += b.success
                n_base += 1
                msg += f", replay {'ok' if b.success else 'fail'}"
            log(f"{msg} ({r.keyframes} keyframes, {r.failed_actions} failed actions, {r.wall_s:.1f} s)"
                + ("" if r.success else f" {r.reason} {r.failures}"))
        rows.append({
            "task": name,
            "variations": n_var,
            "episodes": seeds,
            "expert_success": ok / seeds,
            "replay_success": (ok_base / n_base) if n_base else None,
            "replay_episodes": n_base,
            "mean_keyframes": float(np.mean(keyframes)),
            "failed_actions": failed,
            "wall_s_per_episode": wall / seeds,
            "failed_seeds": failures,
        })
    env.close()
    return rows


@dataclass
class ExpertsBenchConfig(BenchConfig):
    tasks: list | None = field(default=None, metadata={"help": "task names (default: all)"})
    seeds: int = field(default=50, metadata={"help": "episodes per task (variation = seed % variations)"})
    first_seed: int = field(default=0, metadata={"help": "first seed"})
    no_baseline: bool = field(default=False, metadata={"help": "skip the replay baseline"})
    baseline_every: int = field(default=1, metadata={"help": "run the baseline on every N-th seed only"})
    cameras: list | None = field(default=None, metadata={"help": "camera subset (default: SimEnvConfig's)"})
    size: int | None = field(default=None, metadata={"help": "camera width = height, px (default: SimEnvConfig's)"})


def main(argv=None) -> int:
    a = parse_bench(ExpertsBenchConfig, argv, "experts", __doc__.split("\n\n")[0])
    names = a.tasks or list(tasks.task_names())
    for n in names:
        tasks.get_task(n)  # unknown names fail before any work
    rows = table(names, a.seeds, a.first_seed, baseline=not a.no_baseline, log=lambda m: print(m, flush=True),
                 cameras=a.cameras, size=a.size, baseline_every=a.baseline_every)
    shown = [{k: v for k, v in r.items() if k != "failed_seeds"} for r in rows]
    print_table(f"Scripted experts through the executor ({a.seeds} seeds per task)", shown)
    write_json(a.result_path("experts"), "experts", rows, command=" ".join(["rvt-ros bench experts", *(argv if argv is not None else sys.argv[1:])]))
    return 0 if all(r["expert_success"] >= 0.95 for r in rows) else 1


if __name__ == "__main__":
    sys.exit(main())
