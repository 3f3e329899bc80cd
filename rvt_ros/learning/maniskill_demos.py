"""ManiSkill's planner demonstrations recorded as a person teleoperating would record them:
continuous joint trajectories through the controller interface, and no /rvt/action keyframes
(training finds them with rvt_ros.data.keyframes). Runs in the ManiSkill environment:

    .venv-maniskill/bin/python -m rvt_ros.learning.maniskill_demos --tasks all --episodes 100 --out bags/maniskill

Per scene (task, seed; seeds consecutive from --seeds, in the train range): ManiSkill's planner
solves it in a physics-only copy (rvt_ros.sim.maniskill_planner); the world then plays it under our
controllers. The arm's motion goes out in pieces, one JointTrajectory from each gripper command to
the next, each at the moment it starts; each gripper change is one hand JointTrajectory at the
moment the planner gives it. The state topics are recorded at every control step (100 Hz), the
cameras at --camera-hz of sim time, and the recording runs --settle-s past the last command. A
scene becomes the bag `<out>/<task>/<task>_v0_s<seed>_t<start>` (the live recorder's naming) when
ManiSkill's verdict at the end is success; a planner failure, a motion our controllers refuse
(faster than the Panda's limits) or a failed replay is counted, and the next seed is tried. Bags
already there for a (task, seed) count, so a rerun continues. --workers W plays W scenes at once,
in W processes.
A summary (JSON) goes to <out>/maniskill_demos.json.
"""
from __future__ import annotations

import argparse
import itertools
import json
import time
from concurrent.futures import FIRST_COMPLETED, Future, wait
from dataclasses import asdict, dataclass, field
from pathlib import Path
from types import SimpleNamespace

import numpy as np
from tqdm import tqdm

from rvt_ros.core import franka
from rvt_ros.core import seeds as seed_registry
from rvt_ros.core.arguments import add_arguments, from_arguments
from rvt_ros.core.memory import keep_freed_memory
from rvt_ros.data.episode_bag import EpisodeBag
from rvt_ros.data.recording import episode_name, parse_episode_name
from rvt_ros.learning.workers import spawn_pool
from rvt_ros.sim.camera import CAMERA_NAMES
from rvt_ros.sim.controller import TrajectoryError
from rvt_ros.sim.maniskill import CONTROL_HZ, TASKS, ManiSkillWorld
from rvt_ros.sim.maniskill_planner import PlannedMotion, planned_motion


@dataclass
class ManiSkillDemoConfig:
    tasks: list = field(default_factory=lambda: ["all"], metadata={"help": f"ManiSkill task(s) of {' '.join(TASKS)}, or 'all'"})
    episodes: int = field(default=100, metadata={"help": "successful demonstrations per task"})
    out: str = field(default="bags/maniskill", metadata={"help": "folder of task folders of bag folders (created)"})
    seed_start: int = field(default=0, metadata={"flag": "--seeds", "help": "first seed (train range)"})
    max_attempts: int | None = field(default=None, metadata={"help": "attempts per task at most (default 2 * episodes + 10)"})
    cameras: tuple = field(default=CAMERA_NAMES, metadata={"help": f"camera subset of {' '.join(CAMERA_NAMES)}"})
    size: int = field(default=128, metadata={"help": "camera width = height, px"})
    camera_hz: float = field(default=5.0, metadata={"help": "frame sets per second of sim time (camera_node's default rate)"})
    settle_s: float = field(default=1.0, metadata={"help": "recording after the last command, s of sim time"})
    workers: int = field(default=1, metadata={"help": "processes, each with its own ManiSkill world"})

    def task_list(self) -> list[str]:
        return list(TASKS) if list(self.tasks) == ["all"] else list(self.tasks)


def commands(motion: PlannedMotion) -> list[tuple[float, str, SimpleNamespace]]:
    """The motion as teleoperation commands [(send time s, "arm" | "hand", goal)]: an arm piece from
    one gripper change to the next, and a hand goal at each change. Goals carry joint_names,
    times_s (from their send time), positions, velocities and accelerations (None)."""
    t, arm, fingers = motion.times_s, motion.arm, motion.fingers
    changes = [j for j in range(1, len(t)) if abs(fingers[j] - fingers[j - 1]) > 1e-9]
    out = []

    def goal(names, times, positions):
        return SimpleNamespace(joint_names=list(names), times_s=list(times), positions=list(positions), velocities=None, accelerations=None)

    starts = [0, *changes]
    ends = [*(j - 1 for j in changes), len(t) - 1]
    for begin, end in zip(starts, ends):
        if end > begin:
            out.append((float(t[begin]), "arm", goal(franka.ARM_JOINTS, t[begin + 1:end + 1] - t[begin], arm[begin + 1:end + 1])))
    for j in changes:
        out.append((float(t[j - 1]), "hand", goal(franka.FINGER_JOINTS, [t[j] - t[j - 1]], [np.array([fingers[j]] * 2)])))
    return sorted(out, key=lambda c: (c[0], c[1] != "hand"))


def record(world: ManiSkillWorld, motion: PlannedMotion, config: ManiSkillDemoConfig) -> tuple[EpisodeBag, bool]:
    """Play `motion` in `world` (reset to its scene here) and record it; returns the recording and
    ManiSkill's verdict at the end."""
    world.reset(motion.task, motion.seed)
    rec = EpisodeBag(world, config.cameras)
    pending = commands(motion)
    end_s = max(c[0] + c[2].times_s[-1] for c in pending) + config.settle_s if pending else config.settle_s
    every = max(1, round(CONTROL_HZ / config.camera_hz))
    start, k = world.time_s, 0
    rec.on_state(world.snapshot())
    rec.on_frames(world.frames())
    while world.time_s - start < end_s:
        while pending and pending[0][0] <= world.time_s - start + 1e-9:
            _, which, goal = pending.pop(0)
            controller = world.arm if which == "arm" else world.hand
            controller.submit(goal.joint_names, goal.times_s, goal.positions, now_s=world.time_s)
            (rec.on_arm_goal if which == "arm" else rec.on_hand_goal)(goal, world.time_s)
        world.step()
        k += 1
        rec.on_state(world.snapshot())
        if k % every == 0:
            rec.on_frames(world.frames())
    rec.finish()
    return rec, world.success()


def existing_seeds(out: Path, task: str) -> set[int]:
    found = set()
    for path in (out / task).glob(f"{task}_v*"):
        parsed = parse_episode_name(path.name)
        if parsed and parsed[0] == task:
            found.add(parsed[2])
    return found


_world: ManiSkillWorld | None = None  # this process's world, built at its first scene


def _close_world() -> None:
    global _world
    if _world is not None:
        _world.close()
        _world = None


def attempt(config: ManiSkillDemoConfig, task: str, seed: int) -> tuple[str, str]:
    """One scene in this process's world -> (outcome, why): "kept" (its bag written),
    "planner_failed", "refused" (our controllers refused the planner's motion: faster than the
    Panda's limits) or "replay_failed"."""
    global _world
    motion = planned_motion(task, seed)
    if not motion.planner_success:
        return "planner_failed", ""
    if _world is None:
        _world = ManiSkillWorld(task, seed, config.cameras, config.size, config.size)
    try:
        rec, success = record(_world, motion, config)
    except TrajectoryError as e:
        return "refused", str(e)
    if not success:
        return "replay_failed", "the planner's motion did not succeed when replayed"
    out = Path(config.out) / task
    out.mkdir(parents=True, exist_ok=True)
    rec.write(out / episode_name(rec.episode))
    return "kept", ""


def _in_this_process(fn, *args) -> Future:
    future = Future()
    future.set_result(fn(*args))
    return future


def generate(config: ManiSkillDemoConfig, log=print) -> dict:
    """Record config.episodes successful demonstrations per task; returns the summary. With
    config.workers > 1 the scenes run in that many spawned processes, each with its own world; no
    more scenes run at once than are still wanted, so no bag is recorded beyond --episodes."""
    if config.seed_start not in seed_registry.TRAIN:
        raise ValueError(f"demonstrations come from the train range {seed_registry.TRAIN}, not seed {config.seed_start}")
    keep_freed_memory()
    out = Path(config.out)
    summary = {"config": asdict(config), "tasks": {}}
    pool = spawn_pool(config.workers) if config.workers > 1 else None
    submit = pool.submit if pool is not None else _in_this_process
    try:
        for task in config.task_list():
            done = existing_seeds(out, task)
            stats = {"kept": len(done), "planner_failed": 0, "refused": 0, "replay_failed": 0, "seconds": 0.0, "attempts": 0}
            limit = config.max_attempts if config.max_attempts is not None else 2 * config.episodes + 10
            seeds = (s for s in itertools.count(config.seed_start) if s not in done)
            t0, running = time.monotonic(), {}
            bar = tqdm(total=config.episodes, initial=min(len(done), config.episodes), desc=task, unit="demo")
            while True:
                while stats["kept"] + len(running) < config.episodes and stats["attempts"] < limit:
                    seed = next(seeds)
                    stats["attempts"] += 1
                    running[submit(attempt, config, task, seed)] = seed
                if not running:
                    break
                finished, _ = wait(running, return_when=FIRST_COMPLETED)
                for future in finished:
                    seed, (outcome, why) = running.pop(future), future.result()
                    stats[outcome] += 1
                    if outcome == "kept":
                        bar.update(1)
                    elif why:
                        log(f"{task} seed {seed}: {why}")
            bar.close()
            stats["seconds"] = round(time.monotonic() - t0, 1)
            summary["tasks"][task] = stats
            log(f"{task}: {stats}")
    finally:
        if pool is not None:
            pool.shutdown()
        _close_world()
    out.mkdir(parents=True, exist_ok=True)
    (out / "maniskill_demos.json").write_text(json.dumps(summary, indent=2))
    return summary


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description="ManiSkill planner demonstrations as teleoperation bags (no keyframes)")
    add_arguments(parser, ManiSkillDemoConfig)
    config = from_arguments(ManiSkillDemoConfig, parser.parse_args(argv))
    generate(config)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
