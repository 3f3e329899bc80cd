"""The pybullet world: table + Panda + a task scene, and the physics loop with its two controllers.

`build_scene(client, task, variation, seed)` is the one scene builder. sim_node's physics world,
camera_node's render mirror and the in-process tools (generate/eval) all call it, so a scene is a
pure function of (task, variation, seed).

    world = World(task="stack_blocks", variation=0, seed=0)
    world.arm.submit(ARM_JOINTS, [2.0], [q_goal], now_s=world.time_s)
    world.step(480)                   # 2 s of sim time at 240 Hz
    snap = world.snapshot()           # SceneState: what /joint_states + /sim/object_* carry
    mirror = build_scene(pb.connect(pb.DIRECT), "stack_blocks", 0, 0, physics=False)
    mirror.apply(snap)                # the mirror now shows the same state
"""
from __future__ import annotations

import os

import numpy as np
import pybullet as pb

from rvt_ros.core import franka
from rvt_ros.sim import tasks
from rvt_ros.sim.camera import render_frames
from rvt_ros.sim.controller import ARM, HAND, JointTrajectoryController
from rvt_ros.sim.panda import JOINT_NAMES, Panda
from rvt_ros.sim.state import SceneState

PHYSICS_HZ = 240
TIME_STEP_S = 1.0 / PHYSICS_HZ
GRAVITY_MPS2 = 9.81
#: The table: its top surface is the plane z = 0 of panda_link0; the robot base stands on it.
TABLE_HALF_EXTENTS_M = (0.7, 0.9, 0.025)
TABLE_CENTER_XY_M = (0.3, 0.0)
TABLE_RGB = (0.78, 0.66, 0.5)


class Scene:
    """Table, Panda and task bodies built into one pybullet client (see build_scene)."""

    def __init__(self, client: int, table: int, panda: Panda, task: tasks.TaskScene):
        self.client = client
        self.table = table
        self.panda = panda
        self.task = task
        self.object_joint_names = tuple(n for b in task.bodies for n in b.joints)

    def snapshot(self, time_s: float) -> SceneState:
        js = self.panda.joint_states()
        poses, jpos, jvel = [], [], []
        for b in self.task.bodies:
            pos, quat = pb.getBasePositionAndOrientation(b.body_id, physicsClientId=self.client)
            poses.append([*pos, *quat])
            for j in b.joint_indices:
                s = pb.getJointState(b.body_id, j, physicsClientId=self.client)
                jpos.append(s[0])
                jvel.append(s[1])
        return SceneState(
            float(time_s), js.names, js.position, js.velocity, js.effort,
            np.array(poses, dtype=float).reshape(-1, 7), self.object_joint_names, np.array(jpos), np.array(jvel),
        )

    def apply(self, state: SceneState) -> None:
        """Teleport robot joints, bodies and prop joints to `state` (render mirrors; no physics)."""
        if len(state.object_poses) != len(self.task.bodies):
            raise ValueError(f"state has {len(state.object_poses)} object poses, scene has {len(self.task.bodies)} bodies")
        self.panda.set_all_joints(state.joint_dict())
        for b, p in zip(self.task.bodies, state.object_poses):
            pb.resetBasePositionAndOrientation(b.body_id, p[:3].tolist(), p[3:].tolist(), physicsClientId=self.client)
        prop_joints = dict(zip(state.object_joint_names, state.object_joint_position))
        for b in self.task.bodies:
            for name, j in zip(b.joints, b.joint_indices):
                if name in prop_joints:
                    pb.resetJointState(b.body_id, j, float(prop_joints[name]), 0.0, physicsClientId=self.client)

    def object_state(self) -> tasks.ObjectState:
        fingers = self.panda.joint_states().position[7:9]
        return tasks.read_state(self.client, self.task, fingers)

    def success(self) -> bool:
        return bool(tasks.get_task(self.task.task).success(self.task, self.object_state()))

    def episode(self, stamp_s: float, start_s: float, success: bool | None = None) -> dict:
        """The /sim/episode message (msg_schemas/sim_episode.schema.json)."""
        t = self.task
        return {
            "task": t.task,
            "variation": t.variation,
            "seed": t.seed,
            "description": t.description,
            "descriptions": list(t.descriptions),
            "bodies": [b.to_dict() for b in t.bodies],
            "object_joints": list(self.object_joint_names),
            "info": t.info,
            "success": bool(self.success() if success is None else success),
            "start_stamp": float(start_s),
            "stamp": float(stamp_s),
        }


def configure_physics(client: int) -> None:
    pb.setGravity(0, 0, -GRAVITY_MPS2, physicsClientId=client)
    pb.setTimeStep(TIME_STEP_S, physicsClientId=client)
    pb.setPhysicsEngineParameter(numSolverIterations=100, physicsClientId=client)


def build_table(client: int) -> int:
    hx, hy, hz = TABLE_HALF_EXTENTS_M
    col = pb.createCollisionShape(pb.GEOM_BOX, halfExtents=[hx, hy, hz], physicsClientId=client)
    vis = pb.createVisualShape(pb.GEOM_BOX, halfExtents=[hx, hy, hz], rgbaColor=[*TABLE_RGB, 1], physicsClientId=client)
    return pb.createMultiBody(
        0, col, vis, basePosition=[TABLE_CENTER_XY_M[0], TABLE_CENTER_XY_M[1], -hz], physicsClientId=client
    )


def build_scene(
    client: int,
    task: str,
    variation: int,
    seed: int,
    physics: bool = True,
    grip_force_n: float = franka.GRIP_FORCE_N,
    robot_visual: str = "simple",
) -> Scene:
    """Build table + Panda (at Q_READY, fingers open) + the task's props for (task, variation, seed)
    into an empty pybullet client. physics=False builds a render-only mirror (no gravity setup, no
    finger gear constraint); the bodies, ids and initial poses are identical either way.
    robot_visual: the Panda's looks (rvt_ros.sim.panda.ROBOT_VISUALS); mirrors must match."""
    if physics:
        configure_physics(client)
    table = build_table(client)
    panda = Panda(client, physics=physics, grip_force_n=grip_force_n, visual=robot_visual)
    scene = tasks.build_task(client, task, variation, seed)
    return Scene(client, table, panda, scene)


class World:
    """The physics world: a pybullet client (DIRECT, or GUI), the scene, the arm and hand
    controllers, and sim time (steps / PHYSICS_HZ). Stepping is as fast as the caller calls
    step(); sim_node paces it to real time."""

    def __init__(
        self, task: str = "stack_blocks", variation: int = 0, seed: int = 0, gui: bool = False,
        grip_force_n: float = franka.GRIP_FORCE_N,
        robot_visual: str = "simple",
    ):
        self.robot_visual = robot_visual
        if not 0 < grip_force_n <= franka.GRIP_FORCE_N:
            raise ValueError(f"grip force {grip_force_n} N not in (0, {franka.GRIP_FORCE_N}] N")
        self.grip_force_n = float(grip_force_n)
        if gui and not os.environ.get("DISPLAY"):
            # pybullet's GUI would exit the whole process on "cannot connect to X server".
            raise RuntimeError("the pybullet GUI needs a display, and DISPLAY is not set")
        self.client = pb.connect(pb.GUI if gui else pb.DIRECT)
        if gui:
            pb.configureDebugVisualizer(pb.COV_ENABLE_GUI, 0, physicsClientId=self.client)
        self.steps = 0
        self.scene: Scene | None = None
        self.start_s = 0.0
        try:
            self.reset(task, variation, seed)
        except Exception:
            pb.disconnect(self.client)
            raise

    @property
    def time_s(self) -> float:
        return self.steps * TIME_STEP_S

    def reset(self, task: str, variation: int, seed: int, restart_clock: bool = False) -> Scene:
        """Rebuild the world for (task, variation, seed). Sim time keeps running (the clock never
        goes back, as /clock must not), unless restart_clock: then it starts again at 0, so that the
        scene plays out bit for bit the same whatever ran before it (sim time's magnitude enters the
        controllers' float arithmetic, and contact physics amplifies the last bits). Raises
        ValueError for an unknown task or variation, leaving the old scene."""
        t = tasks.get_task(task)
        t.check_variation(variation)
        if seed < 0:
            raise ValueError(f"seed must be >= 0, got {seed}")
        pb.resetSimulation(physicsClientId=self.client)
        if restart_clock:
            self.steps = 0
        self.scene = build_scene(
            self.client, task, variation, seed, grip_force_n=self.grip_force_n, robot_visual=self.robot_visual
        )
        self.arm = JointTrajectoryController(ARM, franka.Q_READY)
        self.hand = JointTrajectoryController(HAND, np.full(2, franka.FINGER_MAX_M))
        self.start_s = self.time_s
        return self.scene

    def step(self, n: int = 1) -> None:
        """Advance physics n steps of TIME_STEP_S, driving the motors from the controllers."""
        panda = self.scene.panda
        task = tasks.get_task(self.scene.task.task)
        for _ in range(n):
            t = self.time_s + TIME_STEP_S  # the set point for the end of this step
            q, dq = self.arm.sample(t)
            fingers, _ = self.hand.sample(t)
            panda.command(q, float(fingers[0]), dq)
            pb.stepSimulation(physicsClientId=self.client)
            self.steps += 1
            task.on_physics_step(self.client, self.scene.task)

    def snapshot(self) -> SceneState:
        return self.scene.snapshot(self.time_s)

    def episode(self, success: bool | None = None) -> dict:
        return self.scene.episode(self.time_s, self.start_s, success)

    def frames(self, specs) -> dict:
        """Render camera specs (rvt_ros.sim.camera.CameraSpec) right here, now: {name: Frame}."""
        return render_frames(self.scene, specs, self.time_s)

    def close(self) -> None:
        if pb.isConnected(self.client):
            pb.disconnect(self.client)


__all__ = ["PHYSICS_HZ", "TIME_STEP_S", "SceneState", "Scene", "World", "build_scene", "JOINT_NAMES"]
