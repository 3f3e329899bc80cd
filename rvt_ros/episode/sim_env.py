"""The in-process environment: the sim World, its cameras, fusion and the keyframe Executor in one
process, stepping physics as fast as it goes (no ROS). `rvt-ros generate` and `rvt-ros eval` run
EpisodeRunner over it; the ROS graph runs the same pieces as nodes:

    sim_node      -> World (physics + the two trajectory controllers)
    camera_node   -> rvt_ros.sim.camera.render_frames (here straight from the physics world)
    fusion_node   -> rvt_ros.perception.fusion.fuse (the same function: no train/serve skew)
    executor_node -> rvt_ros.control.executor.Executor (fed joint states at the sim_node rate)

    env = make_env("stack_blocks", variation=0, seed=3, config=SimEnvConfig(cameras=("front", "wrist")))
    obs = env.observe()                 # Observation: fused cloud, fingers, true state, stamp = sim time
    status = env.execute(action_dict)   # /rvt/action dict -> the executor's final status dict
    env.success(); env.reset("stack_blocks", 0, 4); env.close()

Hooks for bag writers (all optional callables, see SimEnvHooks): every state snapshot, every
frame set (at each decision and every `frame_every_steps` control steps), every controller goal and
executor status, so a generated bag carries the same topics as a live recording.
"""
from __future__ import annotations

import json
from dataclasses import dataclass, field
from typing import Callable

import numpy as np

from rvt_ros.control.executor import ArmGoal, Executor, ExecutorConfig, HandGoal, PathMarker, Status
from rvt_ros.core import franka
from rvt_ros.core.workspace import Workspace
from rvt_ros.episode.loop import Observation
from rvt_ros.perception.fusion import CameraFrame, fuse
from rvt_ros.sim.camera import CAMERA_NAMES, camera_specs
from rvt_ros.sim.controller import TrajectoryError
from rvt_ros.sim.world import World


@dataclass
class SimEnvConfig:
    """cameras: any subset of rvt_ros.sim.camera.CAMERA_NAMES, width x height px each.
    workspace: the fusion crop (the checkpoint's, for a policy). voxel_size_m: fusion's down-sampling.
    control_steps: physics steps (240 Hz) between joint-state updates and executor ticks (2 = the
    sim_node rate of 120 Hz). frame_every_steps: also capture a frame set every N control steps
    while executing (0 = only at decisions); only when a hook wants frames.
    settle_steps: physics steps at reset before the first observation (props come to rest).
    action_timeout_s: sim time an action may take before the executor is stopped (a failure).
    """

    cameras: tuple[str, ...] = CAMERA_NAMES
    width: int = 128
    height: int = 128
    workspace: Workspace = field(default_factory=Workspace.sim_table)
    voxel_size_m: float = 0.0
    control_steps: int = 2
    frame_every_steps: int = 0
    settle_steps: int = 24
    action_timeout_s: float = 30.0
    executor: ExecutorConfig = field(default_factory=ExecutorConfig)


@dataclass
class SimEnvHooks:
    """Optional callbacks (bag writers, progress): state(SceneState), frames({name: Frame}),
    arm_goal(ArmGoal, now_s), hand_goal(HandGoal, now_s), status(dict), action(dict), path(PathMarker)."""

    state: Callable | None = None
    frames: Callable | None = None
    arm_goal: Callable | None = None
    hand_goal: Callable | None = None
    status: Callable | None = None
    action: Callable | None = None
    path: Callable | None = None


class SimEnv:
    """See the module docstring. One World, one Executor; not thread-safe."""

    def __init__(self, task: str = "stack_blocks", variation: int = 0, seed: int = 0, config: SimEnvConfig | None = None,
                 hooks: SimEnvHooks | None = None, world: World | None = None, executor: Executor | None = None):
        self.config = config or SimEnvConfig()
        self.hooks = hooks or SimEnvHooks()
        self.specs = camera_specs(list(self.config.cameras), self.config.width, self.config.height)
        self.world = world or World(task, variation, seed)
        self.executor = executor or Executor(self.config.executor)
        self.rejected: list[str] = []  # controller rejections (as sim_node logs them)
        if world is not None:
            self.world.reset(task, variation, seed, restart_clock=True)
        self._settle()

    # ---- episode ------------------------------------------------------------------------------
    @property
    def time_s(self) -> float:
        return self.world.time_s

    @property
    def scene(self):
        return self.world.scene

    def description(self) -> str:
        return self.world.scene.task.description

    def episode(self) -> dict:
        """The /sim/episode dict now."""
        return self.world.episode()

    def reset(self, task: str, variation: int, seed: int) -> None:
        """A new scene at sim time 0, a fresh executor state, props settled: a scene's episode is the
        same whichever scenes this process ran before (eval and generate workers share none)."""
        self.world.reset(task, variation, seed, restart_clock=True)
        self.executor = Executor(self.executor.config, self.executor.ik)
        self.rejected = []
        self._settle()

    def _settle(self) -> None:
        self._feed_state()
        self.world.step(self.config.settle_steps)
        self._feed_state()

    def success(self) -> bool:
        return self.world.scene.success()

    def close(self) -> None:
        self.world.close()

    # ---- sensing ------------------------------------------------------------------------------
    def _feed_state(self):
        snap = self.world.snapshot()
        self.executor.joint_state(snap.joint_names, snap.joint_position, snap.joint_velocity, snap.time_s)
        if self.hooks.state is not None:
            self.hooks.state(snap)
        return snap

    def capture(self) -> dict:
        """Render a frame set now ({name: rvt_ros.sim.camera.Frame}, stamped sim time)."""
        frames = self.world.frames(self.specs)
        if self.hooks.frames is not None:
            self.hooks.frames(frames)
        return frames

    def observe(self, after_s: float | None = None) -> Observation:
        """A frame set stamped after `after_s` (steps physics once if now is not later), fused with
        the same code as fusion_node; the cloud also goes to the executor, as /rvt/points would."""
        if after_s is not None and self.world.time_s <= after_s:
            self.world.step(1)
        snap = self._feed_state()
        frames = self.capture()
        cloud = fuse([CameraFrame(f.name, f.stamp_s, f.rgb, f.depth, f.K, f.pose) for f in frames.values()],
                     self.config.workspace, self.config.voxel_size_m)
        self.executor.points(cloud.points)
        scene = self.world.scene
        return Observation(
            stamp=snap.time_s, fingers_m=np.asarray(snap.joint_position[7:9], dtype=float), points=cloud.points,
            colors=cloud.colors, task_scene=scene.task, object_state=scene.object_state(), success=scene.success(),
            frames=frames,
        )

    # ---- acting -------------------------------------------------------------------------------
    def _apply(self, outs) -> dict | None:
        final = None
        w = self.world
        for o in outs:
            if isinstance(o, ArmGoal):
                try:
                    w.arm.submit(list(o.joint_names), o.times_s, o.positions, o.velocities, o.accelerations, now_s=w.time_s)
                except TrajectoryError as e:  # sim_node logs and ignores it; the executor notices
                    self.rejected.append(f"arm: {e}")
                if self.hooks.arm_goal is not None:
                    self.hooks.arm_goal(o, w.time_s)
            elif isinstance(o, HandGoal):
                # The executor times the fingers from their measured width; after a grasp the hand
                # controller's set point is already at "closed", further away than the fingers
                # (stalled on the object). Time the goal from the set point so the controller's speed
                # check accepts it (the same rejection happens between executor_node and sim_node).
                set_point = w.hand.sample(w.time_s)[0]
                travel = float(np.max(np.abs(o.positions[-1] - set_point)))
                goal = HandGoal(np.maximum(o.times_s, travel / (0.9 * franka.FINGER_SPEED_MPS)), o.positions, o.joint_names)
                try:
                    w.hand.submit(list(goal.joint_names), goal.times_s, goal.positions, now_s=w.time_s)
                except TrajectoryError as e:
                    self.rejected.append(f"hand: {e}")
                if self.hooks.hand_goal is not None:
                    self.hooks.hand_goal(goal, w.time_s)
            elif isinstance(o, PathMarker):
                if self.hooks.path is not None:
                    self.hooks.path(o)
            elif isinstance(o, Status):
                if self.hooks.status is not None:
                    self.hooks.status(o.message)
                if o.message["state"] in ("succeeded", "failed", "stopped"):
                    final = o.message
        return final

    def execute(self, action: dict) -> dict:
        """Send one /rvt/action dict (schema keyframe_action) through the executor and step physics
        until it finishes. Returns the final /executor/status dict (state succeeded | failed | stopped)."""
        if self.hooks.action is not None:
            self.hooks.action(action)
        cfg = self.config
        final = self._apply(self.executor.action(json.dumps(action), self.world.time_s))
        deadline = self.world.time_s + cfg.action_timeout_s
        k = 0
        while final is None:
            self.world.step(cfg.control_steps)
            self._feed_state()
            k += 1
            if cfg.frame_every_steps and self.hooks.frames is not None and k % cfg.frame_every_steps == 0:
                self.capture()
            if self.world.time_s > deadline:
                self._apply(self.executor.stop(self.world.time_s))
                final = {"id": str(action.get("id", "")), "state": "failed", "stamp": self.world.time_s,
                         "reason": f"action took longer than {cfg.action_timeout_s} s (sim time)", "settled_stamp": None}
                if self.hooks.status is not None:
                    self.hooks.status(final)
                break
            final = self._apply(self.executor.tick(self.world.time_s))
        return final


__all__ = ["SimEnv", "SimEnvConfig", "SimEnvHooks"]


def make_env(task: str, variation: int, seed: int, config: SimEnvConfig | None = None) -> SimEnv:
    """A SimEnv on (task, variation, seed) whose executor has warmed up, so that its first action
    takes as long as the rest. generate, eval and the expert table make theirs here."""
    env = SimEnv(task, variation, seed, config)
    env.executor.warm_up()
    return env
