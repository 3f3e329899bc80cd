"""The expert success table: every task's scripted expert run through the real executor logic
(control.Executor) and physics (sim.World) in this process, over many seeds, beside a
non-learning baseline.

    rvt-ros bench experts --seeds 50 --out experts.json          # all tasks
    python -m rvt_ros.learning.experts --tasks open_drawer --seeds 10

Per episode: build (task, variation = seed % num_variations, seed), ask the expert for its
keyframes from the true state, send each to the Executor as a /rvt/action JSON text, step physics
until the executor reports succeeded/failed (a failed action is counted and the episode goes on,
as a policy run would), settle, then evaluate the task's success predicate.

Baseline "replay": the same scene, but the keyframes are the expert's for another seed (same task
and variation) - what a policy that memorised one demonstration and ignored its input would do.
"""
from __future__ import annotations

import argparse
import json
import sys
import time
import uuid
from dataclasses import dataclass, field

import numpy as np

from rvt_ros.control import franka

#: Episodes never take more keyframes than the policy may (its max_steps).
MAX_STEPS = 25
#: Sim time to let things come to rest after the last keyframe, s.
SETTLE_S = 0.5


@dataclass
class EpisodeResult:
    task: str
    variation: int
    seed: int
    success: bool
    keyframes: int
    failed_actions: int
    sim_s: float
    wall_s: float
    failures: list = field(default_factory=list)


def run_keyframes(world, keyframes, executor=None, step_chunk: int = 2) -> tuple[int, list[str]]:
    """Execute keyframes (rvt_ros.sim.tasks.Keyframe) in `world` through an Executor, as
    executor_node would drive sim_node. Returns (failed action count, failure reasons)."""
    from rvt_ros.control.executor import ArmGoal, Executor, HandGoal, Status

    ex = executor or Executor()
    failures: list[str] = []

    def feed() -> None:
        snap = world.snapshot()
        ex.joint_state(snap.joint_names, snap.joint_position, snap.joint_velocity, snap.time_s)

    def apply(outs):
        final = None
        for o in outs:
            if isinstance(o, ArmGoal):
                world.arm.submit(list(o.joint_names), o.times_s, o.positions, o.velocities, o.accelerations, now_s=world.time_s)
            elif isinstance(o, HandGoal):
                # Time the fingers from the hand controller's set point (after a grasp it is at
                # "closed", further than the measured width), as the sim's hand controller wants.
                set_point = world.hand.sample(world.time_s)[0]
                travel = float(np.max(np.abs(o.positions[-1] - set_point)))
                times = np.maximum(o.times_s, travel / (0.9 * franka.FINGER_SPEED_MPS))
                world.hand.submit(list(o.joint_names), times, o.positions, now_s=world.time_s)
            elif isinstance(o, Status) and o.message["state"] in ("succeeded", "failed"):
                final = o.message
        return final

    feed()
    for k, kf in enumerate(keyframes[:MAX_STEPS]):
        action = {"id": uuid.uuid4().hex[:8], "stamp": world.time_s, "step": k, "source": "expert", **kf.to_dict()}
        final = apply(ex.action(json.dumps(action), world.time_s))
        while final is None:
            world.step(step_chunk)
            feed()
            final = apply(ex.tick(world.time_s))
        if final["state"] == "failed":
            failures.append(f"{k} {kf.name}: {final['reason']}")
    return len(failures), failures


def run_episode(task: str, variation: int, seed: int, replay_seed: int | None = None, executor=None) -> EpisodeResult:
    """One episode of `task` (variation, seed). replay_seed: use the expert keyframes computed in
    the scene of that seed instead (the replay baseline)."""
    from rvt_ros.sim import tasks
    from rvt_ros.sim.world import PHYSICS_HZ, World

    t = tasks.get_task(task)
    wall0 = time.perf_counter()
    world = World(task, variation, seed)
    try:
        world.step(24)  # let the props settle on the table
        if replay_seed is None:
            keyframes = t.expert(world.scene.task, world.scene.object_state())
        else:
            other = World(task, variation, replay_seed)
            try:
                other.step(24)
                keyframes = t.expert(other.scene.task, other.scene.object_state())
            finally:
                other.close()
        t0 = world.time_s
        failed, reasons = run_keyframes(world, keyframes, executor)
        world.step(int(SETTLE_S * PHYSICS_HZ))
        ok = world.scene.success()
        return EpisodeResult(task, variation, seed, ok, min(len(keyframes), MAX_STEPS), failed, world.time_s - t0,
                             time.perf_counter() - wall0, reasons)
    finally:
        world.close()


def table(task_names, seeds: int, first_seed: int = 0, baseline: bool = True, log=print) -> list[dict]:
    """Rows {task, variations, episodes, expert_success, replay_success, ...} over `seeds` seeds each."""
    from rvt_ros.control.executor import Executor
    from rvt_ros.sim import tasks

    ex = Executor()
    ex.warm_up()
    rows = []
    for name in task_names:
        n_var = tasks.get_task(name).num_variations()
        ok = ok_base = failed = 0
        keyframes, wall = [], 0.0
        failures = []
        for s in range(first_seed, first_seed + seeds):
            # A fresh executor per episode: no state (last gripper command) carries over.
            r = run_episode(name, s % n_var, s, executor=Executor(ik=ex.ik))
            ok += r.success
            failed += r.failed_actions
            keyframes.append(r.keyframes)
            wall += r.wall_s
            if not r.success:
                failures.append({"seed": r.seed, "variation": r.variation, "failures": r.failures})
            msg = f"{name} seed {s} var {r.variation}: expert {'ok' if r.success else 'FAIL'}"
            if baseline:
                # Another seed of the same variation: its layout differs, its goal does not.
                other = s + n_var * (1 + (s * 7919) % 5)
                b = run_episode(name, s % n_var, s, replay_seed=other, executor=Executor(ik=ex.ik))
                ok_base += b.success
                msg += f", replay {'ok' if b.success else 'fail'}"
            log(f"{msg} ({r.keyframes} keyframes, {r.failed_actions} failed actions, {r.wall_s:.1f} s) {r.failures if not r.success else ''}")
        rows.append({
            "task": name,
            "variations": n_var,
            "episodes": seeds,
            "expert_success": ok / seeds,
            "replay_success": (ok_base / seeds) if baseline else None,
            "mean_keyframes": float(np.mean(keyframes)),
            "failed_actions": failed,
            "wall_s_per_episode": wall / seeds,
            "failed_seeds": failures,
        })
    return rows


def main(argv=None) -> int:
    from rvt_ros.report import print_table, write_json
    from rvt_ros.sim import tasks

    p = argparse.ArgumentParser(prog="rvt-ros bench experts", description=__doc__.split("\n\n")[0])
    p.add_argument("--tasks", nargs="*", default=None, help="task names (default: all)")
    p.add_argument("--seeds", type=int, default=50, help="episodes per task (variation = seed %% variations)")
    p.add_argument("--first-seed", type=int, default=0)
    p.add_argument("--no-baseline", action="store_true", help="skip the replay baseline")
    p.add_argument("--out", default="experts.json", help="JSON output path")
    a = p.parse_args(argv)
    names = a.tasks or list(tasks.task_names())
    for n in names:
        tasks.get_task(n)  # unknown names fail before any work
    rows = table(names, a.seeds, a.first_seed, baseline=not a.no_baseline, log=lambda m: print(m, flush=True))
    shown = [{k: v for k, v in r.items() if k != "failed_seeds"} for r in rows]
    print_table(f"Scripted experts through the executor ({a.seeds} seeds per task)", shown)
    write_json(a.out, "experts", rows, command=" ".join(["rvt-ros bench experts", *(argv if argv is not None else sys.argv[1:])]))
    return 0 if all(r["expert_success"] >= 0.95 for r in rows) else 1


if __name__ == "__main__":
    sys.exit(main())
