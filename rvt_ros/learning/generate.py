"""`rvt-ros generate`: scripted expert demonstrations as rosbag2 MCAP bags, in one process.

    rvt-ros generate --task stack_blocks --episodes 100 --out bags/train [--variations 0 1] \
        [--seeds 0 | --seeds 0:200] [--cameras front wrist] [--size 128] [--capture-every K] [--workers W]
    rvt-ros generate --task all --episodes 100 --seeds 0 --out bags/train     # 100 per registered task
    rvt-ros generate --task all --episodes 25 --seeds 100000 --out bags/heldout   # a disjoint seed range
    rvt-ros generate --task slide_block_to_target --episodes 100 --seeds 1000:2000 --recovery --out bags/train
        # recovery demonstrations: deliberate misses (Task.perturbed_expert), each followed by the expert again

Each attempt is one episode of the shared episode logic (rvt_ros.episode.loop.EpisodeRunner
with ExpertDecider) over the in-process SimEnv (the sim World, its cameras, fusion and the real
keyframe Executor), stepping physics as fast as it goes. Attempt (task, variation, seed):
    seeds: consecutive from --seeds START (at most STOP, exclusive, with START:STOP), per task;
    variation = variations[seed % len(variations)] (default: all of the task's variations).
An attempt that succeeds becomes one bag folder `<out>/<task>_v<variation>_s<seed>_t<start_stamp>`
(the live recorder's naming, rvt_ros.data.recording.episode_name). A failed attempt (an executor
failure, the expert out of keyframes, max_steps, a scene that cannot be built) is counted, its reason
reported, and nothing is written. Attempts go on with the next seed until --episodes bags exist for
the task (bags already in --out for a (task, seed) count: a rerun continues), or --max-attempts.

A bag holds what a live recording of the expert_demo graph holds (recorder_node's default topics,
the same types, QoS and frames): /sim/episode (latched, at the start and again when it succeeded),
/rvt/command, /rvt/action (one per keyframe, observation_stamp = the frame set it was decided
from), /executor/status, both controller trajectories, /joint_states + /sim/object_poses +
/sim/object_joints at every control step (120 Hz, one stamp each, as sim_node), and per camera
color, depth, camera_info and pose, captured at every keyframe decision and every --capture-every
control steps (0 = decisions only). So rvt_ros.data.dataset.BagDataset reads generated and
recorded bags the same way. Compression: MCAP chunk zstd (rvt_ros.data.bag.COMPRESSION).

Outputs besides the bags: a progress bar (tqdm), failure reasons as they happen, and a summary
(JSON at --report, default <out>/generate_<time>.json): attempts, successes, failures by reason,
demonstrations per second, MB per demonstration.

Parallel: --workers W runs W processes, each with its own SimEnv; the bags kept are the same as a
single process would keep (per task, the first --episodes successful seeds in seed order).
"""
from __future__ import annotations

import argparse
import json
import os
import shutil
import sys
import time
from concurrent.futures import FIRST_COMPLETED, wait
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np
from tqdm import tqdm

from rvt_ros.core import seeds as seed_registry
from rvt_ros.core.arguments import add_arguments, from_arguments
from rvt_ros.core.limits import MAX_STEPS
from rvt_ros.data.bag import COMPRESSION
from rvt_ros.data.episode_bag import EpisodeBag, StateSerializer
from rvt_ros.data.recording import episode_name, parse_episode_name
from rvt_ros.episode.deciders import ExpertDecider
from rvt_ros.episode.loop import EpisodeRunner, failure_kind
from rvt_ros.episode.sim_env import SimEnvConfig, SimEnvHooks, make_env
from rvt_ros.learning.workers import spawn_pool
from rvt_ros.report import print_table
from rvt_ros.sim import tasks as task_registry
from rvt_ros.sim.camera import CAMERA_NAMES
from rvt_ros.sim.tasks import variation_for_seed

#: Key of the generator's settings in a bag's metadata.yaml custom_data.
GENERATOR_KEY = "rvt_ros.generate"


# ----------------------------------------------------------------------------------------------
# Attempts


def bag_hooks(rec: EpisodeBag) -> SimEnvHooks:
    """The SimEnv callbacks that hand every message of an episode to `rec`."""
    return SimEnvHooks(state=rec.on_state, frames=rec.on_frames, arm_goal=rec.on_arm_goal, hand_goal=rec.on_hand_goal,
                       status=rec.on_status, action=rec.on_action)


@dataclass
class GenerateConfig:
    """tasks: names; episodes: successful demonstrations wanted per task; out: the bag folder root.
    variations: None = all of each task's; seed_start / seed_stop (exclusive, None = open): the
    seed range per task; max_attempts: per task (None: 2 * episodes + 10); cameras, size (px):
    the camera set and resolution; capture_every: also capture a frame set every K control steps
    while executing (0: only at decisions); compression: rvt_ros.data.bag.COMPRESSION; workers:
    processes; action_timeout_s: sim time an action may take (SimEnvConfig); recovery: every
    episode is a recovery demonstration (ExpertDecider's recovery_seed = the episode's seed: the
    expert plans again until the task is solved, and its plans may be deliberate misses)."""

    tasks: list = field(metadata={"help": "task name(s), or 'all' (every registered task)"})
    episodes: int = field(metadata={"help": "successful demonstrations per task"})
    out: str = field(metadata={"help": "folder of bag folders (created)"})
    variations: list | None = field(default=None, metadata={"type": int, "help": "variations to use (default: all; variation = list[seed % len])"})
    seed_start: int = 0
    seed_stop: int | None = None
    max_attempts: int | None = field(default=None, metadata={"help": "attempts per task at most (default 2 * episodes + 10)"})
    cameras: tuple = field(default=CAMERA_NAMES, metadata={"help": f"camera subset of {' '.join(CAMERA_NAMES)}"})
    size: int = field(default=128, metadata={"help": "camera width = height, px (as in the paper)"})
    capture_every: int = field(default=0, metadata={
        "metavar": "K", "help": "also capture a frame set every K control steps (120 Hz) while executing; 0 = at decisions only"})
    compression: str = field(default="storage", metadata={"choices": sorted(COMPRESSION), "help": "bag compression"})
    workers: int = field(default=1, metadata={"help": "processes, each with its own simulator"})
    action_timeout_s: float = 30.0
    recovery: bool = field(default=False, metadata={
        "help": "recovery demonstrations: the expert plans again until solved, and its plans may be deliberate mistakes "
                "(marked perturbed, never a training target)"})

    def attempts_limit(self) -> int:
        return int(self.max_attempts) if self.max_attempts is not None else 2 * int(self.episodes) + 10

    def variation_for(self, task: str, seed: int) -> int:
        return variation_for_seed(task, seed, self.variations)

    def env_config(self):
        return SimEnvConfig(cameras=tuple(self.cameras), width=int(self.size), height=int(self.size),
                            frame_every_steps=int(self.capture_every), action_timeout_s=float(self.action_timeout_s))


@dataclass
class Attempt:
    """One episode: ok; reason (why it failed / ended); bag (the folder written, or None);
    keyframes; sim_s (sim time), wall_s; bag_mb (the folder's size); frame_sets captured."""

    task: str
    variation: int
    seed: int
    ok: bool
    reason: str = ""
    bag: str | None = None
    keyframes: int = 0
    sim_s: float = 0.0
    wall_s: float = 0.0
    bag_mb: float = 0.0
    frame_sets: int = 0
    failures: list = field(default_factory=list)


def folder_mb(path) -> float:
    return sum(f.stat().st_size for f in Path(path).rglob("*") if f.is_file()) / 1e6


def existing_bags(out, task: str) -> dict[int, Path]:
    """{seed: bag folder} of the complete bags of `task` directly in `out` (by the bag naming)."""
    found = {}
    out = Path(out)
    if not out.is_dir():
        return found
    for d in out.iterdir():
        named = parse_episode_name(d.name)
        if named and named[0] == task and d.is_dir() and (d / "metadata.yaml").exists():
            found.setdefault(named[2], d)
    return found


def first_env(config: GenerateConfig):
    """The SimEnv of a worker (or the serial run): on the first scene; every attempt resets it."""
    task = config.tasks[0]
    return make_env(task, config.variation_for(task, config.seed_start), config.seed_start, config.env_config())


def run_attempt(env, config: GenerateConfig, task: str, seed: int, states: StateSerializer | None = None,
                write: bool = True) -> Attempt:
    """One expert episode of (task, variation_for(seed), seed) in `env` (a SimEnv, reset here);
    on success its bag is written into config.out (with write)."""
    wall0 = time.perf_counter()
    variation = config.variation_for(task, seed)
    att = Attempt(task, variation, seed, False)
    rec = EpisodeBag(env, config.cameras, states=states)
    env.hooks = bag_hooks(rec)
    try:
        try:
            env.reset(task, variation, seed)
        except ValueError as e:  # an impossible scene (seed, variation)
            att.reason = f"scene: {e}"
            return att
        t0 = env.time_s
        decider = ExpertDecider(recovery_seed=seed if config.recovery else None)
        result = EpisodeRunner(env, decider, max_steps=MAX_STEPS).run()
        att.keyframes = len(result.steps)
        att.sim_s = env.time_s - t0
        att.frame_sets = rec.frame_sets
        att.failures = [f"step {s.step} {s.action.get('name', '')}: {s.result.get('state')}: {s.result.get('reason', '')}"
                        for s in result.steps if s.result is not None and s.result.get("state") != "succeeded"]
        if env.rejected:
            att.failures += [f"controller rejected: {r}" for r in env.rejected]
        if not result.success:
            att.reason = result.reason or result.outcome
            return att
        rec.finish()
        att.ok = True
        att.reason = result.reason
        if write:
            settings = {k: v for k, v in asdict(config).items() if k not in ("tasks", "out", "workers")}
            path = rec.write(Path(config.out) / episode_name(rec.episode), config.compression,
                             {GENERATOR_KEY: json.dumps(settings)})
            att.bag = str(path)
            att.bag_mb = folder_mb(path)
        return att
    except Exception as e:  # noqa: BLE001 - one broken attempt is a counted failure, never the end of the run
        att.ok, att.reason = False, f"error: {type(e).__name__}: {e}"
        return att
    finally:
        env.hooks = SimEnvHooks()
        att.wall_s = time.perf_counter() - wall0


# ----------------------------------------------------------------------------------------------
# Worker processes

_WORKER: dict = {}


def _worker_init(config_dict: dict) -> None:
    config = GenerateConfig(**config_dict)
    _WORKER.update(config=config, env=first_env(config), states=StateSerializer())


def _worker_attempt(task: str, seed: int) -> Attempt:
    return run_attempt(_WORKER["env"], _WORKER["config"], task, seed, _WORKER["states"])


# ----------------------------------------------------------------------------------------------
# A run


@dataclass
class TaskProgress:
    task: str
    wanted: int
    next_seed: int
    attempts: int = 0
    in_flight: int = 0
    kept: dict = field(default_factory=dict)  # seed -> Attempt (or the existing bag's path) kept
    existing: int = 0

    def needs(self) -> int:
        return self.wanted - len(self.kept)


def generate(config: GenerateConfig, log=print, progress: bool = True) -> dict:
    """Run the attempts of `config` (see the module docstring) -> the summary dict (also the JSON report)."""
    for t in config.tasks:
        task_registry.get_task(t)
        for v in config.variations or ():
            task_registry.get_task(t).check_variation(v)
    if config.seed_start < 0 or (config.seed_stop is not None and config.seed_stop <= config.seed_start):
        raise ValueError(f"bad seed range {config.seed_start}:{config.seed_stop}")
    first = seed_registry.range_of(config.seed_start)
    log(f"seeds from {config.seed_start}: the {first} range ({first.purpose})" if first else
        f"seeds from {config.seed_start}: in no registered range (rvt_ros.core.seeds)")
    if first is not seed_registry.TRAIN:
        log("note: rvt-ros train refuses test-range bags; train only on the train range, hold out validation-range bags")
    out = Path(config.out)
    out.mkdir(parents=True, exist_ok=True)
    limit = config.attempts_limit()
    states = {}
    for t in config.tasks:
        st = TaskProgress(t, int(config.episodes), int(config.seed_start))
        have = existing_bags(out, t)
        for seed in sorted(have):
            if seed >= config.seed_start and (config.seed_stop is None or seed < config.seed_stop) and len(st.kept) < st.wanted:
                st.kept[seed] = str(have[seed])
        st.existing = len(st.kept)
        states[t] = st
    attempts: list[Attempt] = []
    wall0 = time.perf_counter()
    bar = None
    if progress:
        bar = tqdm(total=sum(s.wanted for s in states.values()), initial=sum(len(s.kept) for s in states.values()),
                   desc="demonstrations", unit="demo", dynamic_ncols=True, file=sys.stderr)
    say = (bar.write if bar is not None else log)

    def next_job(st: TaskProgress):
        """The next (task, seed) to try for st, or None (enough in flight or kept, or out of seeds/attempts)."""
        while st.needs() - st.in_flight > 0 and st.attempts < limit:
            seed = st.next_seed
            if config.seed_stop is not None and seed >= config.seed_stop:
                return None
            st.next_seed += 1
            if seed in st.kept:
                continue
            st.attempts += 1
            st.in_flight += 1
            return (st.task, seed)
        return None

    def record(att: Attempt) -> None:
        st = states[att.task]
        st.in_flight -= 1
        attempts.append(att)
        if att.ok:
            st.kept[att.seed] = att
            # in parallel a later seed can finish first: keep the first `wanted` successful seeds
            while len(st.kept) > st.wanted:
                drop = max(st.kept)
                extra = st.kept.pop(drop)
                if isinstance(extra, Attempt) and extra.bag:
                    shutil.rmtree(extra.bag, ignore_errors=True)
                    extra.bag = None
                    extra.reason = "surplus (a parallel worker finished an earlier seed)"
            if bar is not None and att.seed in st.kept:
                bar.update(1)
        else:
            say(f"{att.task} seed {att.seed} (variation {att.variation}): FAILED: {att.reason}"
                + (f" [{'; '.join(att.failures[:3])}]" if att.failures else ""))
        if bar is not None:
            n_fail = sum(not a.ok for a in attempts)
            bar.set_postfix(failed=n_fail, task=att.task)

    jobs = [(t, st) for t, st in states.items()]
    if config.workers <= 1:
        env = first_env(config)
        serializer = StateSerializer()
        try:
            for t, st in jobs:
                while True:
                    job = next_job(st)
                    if job is None:
                        break
                    record(run_attempt(env, config, job[0], job[1], serializer))
        finally:
            env.close()
    else:
        cfg = asdict(config)
        with spawn_pool(config.workers, _worker_init, (cfg,)) as pool:
            pending = set()

            def fill():
                for t, st in jobs:
                    while len(pending) < config.workers:
                        job = next_job(st)
                        if job is None:
                            break
                        pending.add(pool.submit(_worker_attempt, *job))
                    if len(pending) >= config.workers:
                        return

            fill()
            while pending:
                done, _ = wait(pending, return_when=FIRST_COMPLETED)
                for f in done:
                    pending.discard(f)
                    record(f.result())
                fill()
    wall = time.perf_counter() - wall0
    if bar is not None:
        bar.close()
    return summarize(config, states, attempts, wall)


def summarize(config: GenerateConfig, states: dict, attempts: list[Attempt], wall_s: float) -> dict:
    ok = [a for a in attempts if a.ok and a.bag]
    failed = [a for a in attempts if not a.ok]
    kinds: dict[str, int] = {}
    for a in failed:
        k = failure_kind(a.reason)
        kinds[k] = kinds.get(k, 0) + 1
    rows = []
    for t, st in states.items():
        mine = [a for a in attempts if a.task == t]
        good = [a for a in mine if a.ok and a.bag]
        seeds = [a.seed for a in mine]
        rows.append({
            "task": t,
            "wanted": st.wanted,
            "bags": len(st.kept),
            "existing": st.existing,
            "written": len(good),
            "attempts": len(mine),
            "failed": sum(not a.ok for a in mine),
            "seeds": [min(seeds), max(seeds)] if seeds else [],
            "seed_ranges": seed_registry.ranges_of(seeds),
            "mean_keyframes": float(np.mean([a.keyframes for a in good])) if good else None,
            "mean_sim_s": float(np.mean([a.sim_s for a in good])) if good else None,
            "mb_per_demo": float(np.mean([a.bag_mb for a in good])) if good else None,
            "wall_s_per_attempt": float(np.mean([a.wall_s for a in mine])) if mine else None,
        })
    total_mb = float(sum(a.bag_mb for a in ok))
    return {
        "command": "rvt-ros generate",
        "config": asdict(config),
        "tasks": rows,
        "attempts": len(attempts),
        "written": len(ok),
        "failed": len(failed),
        "failures_by_reason": dict(sorted(kinds.items(), key=lambda kv: -kv[1])),
        "failed_attempts": [{"task": a.task, "variation": a.variation, "seed": a.seed, "reason": a.reason, "failures": a.failures}
                            for a in failed],
        "complete": all(st.needs() <= 0 for st in states.values()),
        "wall_s": wall_s,
        "demos_per_s": len(ok) / wall_s if wall_s > 0 else None,
        "s_per_demo": wall_s / len(ok) if ok else None,
        "mb_per_demo": total_mb / len(ok) if ok else None,
        "total_mb": total_mb,
        "bags": sorted(a.bag for a in ok),
        "load_average": list(os.getloadavg()) if hasattr(os, "getloadavg") else None,
    }


# ----------------------------------------------------------------------------------------------
# CLI


def parse_seeds(text: str) -> tuple[int, int | None]:
    """'START' or 'START:STOP' (STOP exclusive) -> (start, stop or None)."""
    parts = str(text).split(":")
    try:
        if len(parts) == 1:
            return int(parts[0]), None
        if len(parts) == 2:
            return int(parts[0]), (int(parts[1]) if parts[1] else None)
    except ValueError:
        pass
    raise argparse.ArgumentTypeError(f"--seeds must be START or START:STOP, got {text!r}")


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="rvt-ros generate", description=__doc__.split("\n\n")[0],
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    add_arguments(p, GenerateConfig, flags={"tasks": "--task"}, skip=("seed_start", "seed_stop", "action_timeout_s"))
    p.add_argument("--seeds", type=parse_seeds, default=(0, None), metavar="START[:STOP]",
                   help=f"seed range per task (default 0, open: the {seed_registry.TRAIN} range; rvt_ros.core.seeds)")
    p.add_argument("--report", help="summary JSON path (default <out>/generate_<time>.json)")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    return p


def main(argv: list[str] | None = None) -> int:
    p = build_parser()
    a = p.parse_args(argv)
    names = list(task_registry.task_names()) if a.tasks == ["all"] else list(a.tasks)
    try:
        for n in names:
            task_registry.get_task(n)
            for v in a.variations or ():
                task_registry.get_task(n).check_variation(v)
    except ValueError as e:
        p.error(str(e))
    if a.recovery:
        lacking = [n for n in names if type(task_registry.get_task(n)).perturbed_expert is task_registry.Task.perturbed_expert]
        if lacking:
            p.error(f"--recovery: no perturbed expert for {lacking}")
    bad = [c for c in a.cameras if c not in CAMERA_NAMES]
    if bad:
        p.error(f"unknown camera(s) {bad}; choose from {list(CAMERA_NAMES)}")
    if a.episodes < 1 or a.size < 8 or a.capture_every < 0 or a.workers < 1:
        p.error("--episodes and --workers must be >= 1, --size >= 8, --capture-every >= 0")
    start, stop = a.seeds
    if start < 0 or (stop is not None and stop <= start):
        p.error(f"bad --seeds range {start}:{stop}")
    config = from_arguments(GenerateConfig, a, tasks=names, seed_start=start, seed_stop=stop, cameras=tuple(a.cameras))
    summary = generate(config, log=lambda m: print(m, flush=True), progress=not a.no_progress)

    print_table(f"rvt-ros generate into {a.out}", [{k: v for k, v in r.items() if k not in ("seeds", "seed_ranges")} | {"seeds": "..".join(map(str, r["seeds"]))}
                                                   for r in summary["tasks"]])
    fmt = lambda v, f: (f % v) if v is not None else "-"  # noqa: E731
    print(f"{summary['written']} bags written, {summary['failed']} of {summary['attempts']} attempts failed; "
          f"{fmt(summary['s_per_demo'], '%.2f')} s per demonstration ({fmt(summary['demos_per_s'], '%.3f')} /s), "
          f"{fmt(summary['mb_per_demo'], '%.2f')} MB per demonstration, {summary['wall_s']:.1f} s in all")
    for reason, n in summary["failures_by_reason"].items():
        print(f"  {n} x {reason}")
    report = Path(a.report) if a.report else Path(a.out) / f"generate_{time.strftime('%Y%m%dT%H%M%S')}_{os.getpid()}.json"
    report.parent.mkdir(parents=True, exist_ok=True)
    summary["command"] = " ".join(["rvt-ros generate", *(argv if argv is not None else sys.argv[1:])])
    report.write_text(json.dumps(summary, indent=2, default=str))
    print(f"summary: {report}")
    if not summary["complete"]:
        print("rvt-ros generate: not every task got its demonstrations (see the failures above; more --max-attempts or seeds?)",
              file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
