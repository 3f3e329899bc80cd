"""A ManiSkillWorld in a process of the ManiSkill environment, driven from this one: the policy,
fusion and the executor need numpy 2's environment, ManiSkill needs its own (numpy < 2).

    world = ManiSkillProcess("pick_cube", seed=3, cameras=("front", "wrist"))
    env = SimEnv("pick_cube", 0, 3, config, world=world)     # rvt_ros.episode.sim_env, unchanged
    world.arm.submit(...); world.step(2); world.snapshot(); world.frames(specs); world.scene.success()

It offers what SimEnv asks of rvt_ros.sim.world.World: time_s, reset, step, snapshot, frames,
episode, the arm and hand controllers (submit, sample) and `scene` (its task as a TaskScene, the
task's verdict as success(); ManiSkill's bodies are not ours, so object_state() has no poses).
The child is `python -m rvt_ros.sim.maniskill_server` of that environment: each request is one
pickled (method, args) on its stdin, each answer one pickled (ok, value) on its stdout.
"""
from __future__ import annotations

import os
import pickle
import subprocess

import numpy as np

from rvt_ros.core.environments import environment_env, environment_python
from rvt_ros.sim.camera import CAMERA_NAMES
from rvt_ros.sim.tasks.base import ObjectState, TaskScene


class ManiSkillProcessError(RuntimeError):
    """The child failed or went away; its message says how."""


class _Controller:
    def __init__(self, owner: "ManiSkillProcess", which: str):
        self.owner, self.which = owner, which

    def submit(self, *args, **kwargs) -> None:
        self.owner._call("submit", self.which, args, kwargs)

    def sample(self, t: float) -> tuple[np.ndarray, np.ndarray]:
        return self.owner._call("sample", self.which, t)


class _Scene:
    """What SimEnv and the episode loop read of a scene: task, success(), object_state()."""

    def __init__(self, owner: "ManiSkillProcess", episode: dict):
        self.owner = owner
        self.task = TaskScene(episode["task"], 0, episode["seed"], list(episode["descriptions"]), bodies=[], info=dict(episode["info"]))

    def success(self) -> bool:
        return self.owner._call("success")

    def object_state(self) -> ObjectState:
        return ObjectState(poses={})


class ManiSkillProcess:
    """See the module docstring. python: the ManiSkill environment's interpreter (default: found by
    rvt_ros.core.environments)."""

    def __init__(self, task: str, seed: int, cameras=CAMERA_NAMES, width: int = 128, height: int = 128, python: str | None = None):
        python = python or environment_python("maniskill")
        self.proc = subprocess.Popen([python, "-m", "rvt_ros.sim.maniskill_server"], stdin=subprocess.PIPE, stdout=subprocess.PIPE,
                                     env=environment_env(dict(os.environ), python))
        self.arm, self.hand = _Controller(self, "arm"), _Controller(self, "hand")
        self._call("build", task, int(seed), tuple(cameras), int(width), int(height))
        self._episode()

    def _call(self, method: str, *args):
        try:
            pickle.dump((method, args), self.proc.stdin)
            self.proc.stdin.flush()
            ok, value = pickle.load(self.proc.stdout)
        except (BrokenPipeError, EOFError) as e:
            raise ManiSkillProcessError(f"the ManiSkill process ended (exit code {self.proc.poll()}) during {method}") from e
        if not ok:
            if isinstance(value, ValueError):  # TrajectoryError included: as the world in this process raises it
                raise value
            raise ManiSkillProcessError(f"{method}: {value}")
        return value

    def _episode(self) -> dict:
        episode = self._call("episode")
        self.scene = _Scene(self, episode)
        self.time_s = episode["stamp"]
        return episode

    def reset(self, task: str, variation: int, seed: int, restart_clock: bool = False) -> None:
        if int(variation) != 0:
            raise ValueError(f"ManiSkill tasks have one variation (0), not {variation}")
        self._call("reset", task, int(seed), bool(restart_clock))
        self._episode()

    def step(self, n: int = 1) -> None:
        self.time_s = self._call("step", int(n))

    def snapshot(self):
        return self._call("snapshot")

    def frames(self, specs=None) -> dict:
        """Every camera of the world now (the cameras it was built with; `specs` must name them)."""
        frames = self._call("frames")
        if specs is not None and {s.name for s in specs} != set(frames):
            raise ValueError(f"asked for cameras {[s.name for s in specs]}, the world renders {sorted(frames)}")
        return frames

    def episode(self, success: bool | None = None) -> dict:
        return self._call("episode", success)

    def planned_motion(self, task: str, seed: int):
        """ManiSkill's planner solution for (task, seed), run in the child (rvt_ros.sim.maniskill_planner.PlannedMotion)."""
        return self._call("planned_motion", task, int(seed))

    def close(self) -> None:
        if self.proc.poll() is None:
            try:
                self._call("close")
            except ManiSkillProcessError:
                pass
            self.proc.stdin.close()
            try:
                self.proc.wait(timeout=30)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait()
