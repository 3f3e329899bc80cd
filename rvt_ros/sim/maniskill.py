"""A world nobody here wrote: one of ManiSkill3's Panda tasks (SAPIEN physics) behind our robot's
facts, stepped by our joint_trajectory_controller, seen by our camera rig, judged by the task.

    world = ManiSkillWorld("pick_cube", seed=400000)
    world.arm.submit(...); world.step()          # the same controllers as rvt_ros.sim.world.World
    world.snapshot()                             # SceneState: the Panda's 9 joints, the task's props
    world.frames()                               # {camera: rvt_ros.sim.camera.Frame}, poses in panda_link0
    world.success()                              # the task's own verdict (info["success"])

It runs in the environment `make install-maniskill` builds (`.venv-maniskill`): mani-skill 3.0.1
pins mplib 0.1.1, which needs numpy < 2, and SAPIEN renders on the CPU through the Mesa 25 Vulkan
driver installed beside that environment (`<venv>/vulkan/lvp_icd.json`).

Choices, each for the same reason (the policy sees and acts as it does in the pybullet world):
- control at CONTROL_HZ with ManiSkill's absolute joint-position controller (`pd_joint_pos`); the
  arm's set point is our controller's sample, the hand's maps our finger opening [0, 0.04] m onto
  ManiSkill's normalized gripper action [-1, 1] (-1: its closed target, -0.01 m, which grips thin objects);
- cameras: our rig (rvt_ros.sim.camera.DEFAULT_CAMERAS) replaces the task's; fixed cameras stand
  where they stand relative to our Panda's base, the wrist camera rides on panda_hand; a camera's
  published intrinsics and pose are SAPIEN's own (`sensor_param`), the calibration a user would have;
- what a task hides from its cameras (PickCube's goal marker) is shown: the policy has only images.
"""
from __future__ import annotations

import os
import sys
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from rvt_ros.core import franka
from rvt_ros.core.transforms import invert, matrix_pose
from rvt_ros.sim.camera import CAMERA_NAMES, Frame, camera_specs
from rvt_ros.sim.controller import ARM, HAND, JointTrajectoryController
from rvt_ros.sim.state import SceneState

#: Where `make install-maniskill` puts the Vulkan driver's manifest, inside the environment.
VULKAN_ICD = Path(sys.prefix) / "vulkan" / "lvp_icd.json"
#: lavapipe's rasterizer threads: none (it draws in the calling thread). Alone that costs about
#: what its default of one thread per core does, and the recorder's and the evaluation's workers
#: already keep every core busy (probe maniskill_world).
RENDER_THREADS = "0"
#: Robot links drawn by no camera: panda_wristcam's RealSense model (PegInsertionSide's robot) is
#: 425k triangles, three quarters of its scene's, and our rig's wrist camera stands in for it.
UNRENDERED_LINKS = ("camera_link",)
CONTROL_HZ = 100  # physics and control at once (ManiSkill's sim_freq; its tasks default to 20 Hz control)


@dataclass(frozen=True)
class ManiSkillTask:
    """One task: ManiSkill's environment id, our command for it, its props for /sim/episode and
    the environment's attribute holding each prop (for /sim/object_poses, in bodies' order)."""

    env_id: str
    description: str
    bodies: tuple[dict, ...]
    actors: tuple[str, ...]
    robot: str = "panda"  # ManiSkill's robot id (PegInsertionSide supports only its panda_wristcam)


TASKS: dict[str, ManiSkillTask] = {
    "pick_cube": ManiSkillTask(
        "PickCube-v1", "pick up the red cube and move it to the green ball",
        ({"name": "cube", "kind": "cube", "color": "red"}, {"name": "goal", "kind": "ball", "color": "green"}),
        ("cube", "goal_site"),
    ),
    "stack_cube": ManiSkillTask(
        "StackCube-v1", "stack the red cube on the green cube",
        ({"name": "cubeA", "kind": "cube", "color": "red"}, {"name": "cubeB", "kind": "cube", "color": "green"}),
        ("cubeA", "cubeB"),
    ),
    "push_cube": ManiSkillTask(
        "PushCube-v1", "push the blue cube onto the target",
        ({"name": "cube", "kind": "cube", "color": "blue"}, {"name": "goal", "kind": "target", "color": "red"}),
        ("obj", "goal_region"),
    ),
    "pull_cube": ManiSkillTask(
        "PullCube-v1", "pull the blue cube onto the target",
        ({"name": "cube", "kind": "cube", "color": "blue"}, {"name": "goal", "kind": "target", "color": "red"}),
        ("obj", "goal_region"),
    ),
    "lift_peg_upright": ManiSkillTask(
        "LiftPegUpright-v1", "stand the peg upright", ({"name": "peg", "kind": "peg"},), ("peg",),
    ),
    "peg_insertion_side": ManiSkillTask(
        "PegInsertionSide-v1", "insert the peg into the hole in the box",
        ({"name": "peg", "kind": "peg"}, {"name": "box", "kind": "box"}), ("peg", "box"), robot="panda_wristcam",
    ),
}


def task_names() -> list[str]:
    return list(TASKS)


def gripper_action(finger_m: float) -> float:
    """Our finger opening [FINGER_MIN_M, FINGER_MAX_M] m -> ManiSkill's gripper action [-1, 1]."""
    return 2.0 * (float(finger_m) - franka.FINGER_MIN_M) / (franka.FINGER_MAX_M - franka.FINGER_MIN_M) - 1.0


def finger_opening(action):
    """ManiSkill's gripper action(s) [-1, 1] -> our finger opening, m (gripper_action's inverse)."""
    return (np.clip(action, -1.0, 1.0) + 1.0) / 2.0 * (franka.FINGER_MAX_M - franka.FINGER_MIN_M) + franka.FINGER_MIN_M


def env_class(task: ManiSkillTask, specs: list, unrendered_links: tuple = UNRENDERED_LINKS):
    """ManiSkill's environment class for `task` with our camera rig in place of its sensors, and
    the robot's `unrendered_links` drawn by no camera."""
    os.environ.setdefault("VK_ICD_FILENAMES", str(VULKAN_ICD))  # before sapien loads Vulkan
    os.environ.setdefault("LP_NUM_THREADS", RENDER_THREADS)  # as above
    import sapien  # lazy: the ManiSkill environment only (make install-maniskill)
    from mani_skill.sensors.camera import CameraConfig  # lazy: as above
    from mani_skill.utils.registration import REGISTERED_ENVS  # lazy: as above (also registers the tasks)

    # SAPIEN's camera frame: x forward, y left, z up; ours (optical): z forward, x right, y down
    optical_to_sapien = np.array([[0.0, -1.0, 0.0, 0.0], [0.0, 0.0, -1.0, 0.0], [1.0, 0.0, 0.0, 0.0], [0.0, 0.0, 0.0, 1.0]])

    def pose(T: np.ndarray):
        return sapien.Pose(T @ optical_to_sapien)

    base = REGISTERED_ENVS[task.env_id].cls

    class RigEnv(base):
        @property
        def _default_sensor_configs(self):
            robot = self.agent.robot
            base_pose = robot.pose.sp.to_transformation_matrix()  # world <- panda_link0
            configs = []
            for s in specs:
                fov = np.radians(s.fov_deg)
                if s.link is None:
                    configs.append(CameraConfig(s.name, pose(base_pose @ s.pose()), s.width, s.height, fov, s.near_m, s.far_m))
                else:
                    configs.append(CameraConfig(s.name, pose(s.mount_matrix()), s.width, s.height, fov, s.near_m, s.far_m,
                                                mount=robot.links_map[s.link]))
            return configs

        def _load_scene(self, options: dict):
            super()._load_scene(options)
            self._hidden_objects.clear()
            for link in self.agent.robot.links:
                if link.name in unrendered_links:
                    for part in link._objs:
                        body = part.entity.find_component_by_type(sapien.render.RenderBodyComponent)
                        if body is not None:
                            part.entity.remove_component(body)

        def _setup_sensors(self, options: dict):
            super()._setup_sensors(options)
            for name in [n for n in self._sensors if n not in {s.name for s in specs}]:  # the robot's own (panda_wristcam)
                del self._sensors[name]

    return RigEnv


def make_env(task: ManiSkillTask, specs: list, obs_mode: str, render_backend: str, unrendered_links: tuple = UNRENDERED_LINKS):
    """ManiSkill's environment for `task` as both the world and the planner's copy run it: one
    scene, CPU physics, joint position control, physics and control at CONTROL_HZ, and no reward
    (nothing reads one). obs_mode and render_backend are ManiSkill's ("none": a physics-only copy)."""
    return env_class(task, specs, unrendered_links)(
        obs_mode=obs_mode, control_mode="pd_joint_pos", robot_uids=task.robot, num_envs=1, reward_mode="none",
        sim_backend="cpu", render_backend=render_backend, sim_config={"sim_freq": CONTROL_HZ, "control_freq": CONTROL_HZ},
    )


class ManiSkillWorld:
    """A ManiSkill3 task stepped at CONTROL_HZ under our arm and hand controllers, with sim time.

    task: a key of TASKS; seed: ManiSkill's episode seed (a scene is a function of task and seed);
    cameras: any subset of CAMERA_NAMES, width x height pixels each; unrendered_links: robot links
    no camera draws."""

    def __init__(self, task: str, seed: int, cameras=CAMERA_NAMES, width: int = 128, height: int = 128,
                 unrendered_links: tuple = UNRENDERED_LINKS):
        self.specs = camera_specs(tuple(cameras), width, height)
        self.unrendered_links = tuple(unrendered_links)
        self._steps = 0
        self.task_name, self.env = "", None
        self.reset(task, seed)

    def _build(self, task: str) -> None:
        """ManiSkill's environment for `task`; the first render compiles the shaders (about a second)."""
        if task not in TASKS:
            raise ValueError(f"unknown ManiSkill task {task!r}; known: {task_names()}")
        if self.env is not None:
            self.env.close()
        self.task_name, self.task = task, TASKS[task]
        self.env = make_env(self.task, self.specs, "state_dict", "cpu", self.unrendered_links)
        self.env.reset(seed=0)
        names = [j.name for j in self.env.agent.robot.get_active_joints()]
        self._joint_order = [names.index(n) for n in franka.ARM_JOINTS + franka.FINGER_JOINTS]
        self.frames()

    @property
    def time_s(self) -> float:
        return self._steps / CONTROL_HZ

    def reset(self, task: str, seed: int, restart_clock: bool = False) -> None:
        """The task's scene for `seed`; the clock keeps running unless restart_clock. Raises
        ValueError for an unknown task."""
        if task != self.task_name:
            self._build(task)
        if restart_clock:
            self._steps = 0
        self.seed = int(seed)
        self.env.reset(seed=self.seed)
        q = self._robot_qpos()
        self.arm = JointTrajectoryController(ARM, q[:7])
        self.hand = JointTrajectoryController(HAND, np.clip(q[7:9], franka.FINGER_MIN_M, franka.FINGER_MAX_M))
        self.start_s = self.time_s
        self._success = bool(self.env.evaluate()["success"][0])
        self._previous_q = None

    def _robot_qpos(self) -> np.ndarray:
        return self.env.agent.robot.get_qpos()[0].cpu().numpy().astype(float)

    def step(self, n: int = 1) -> None:
        """n control steps of 1/CONTROL_HZ s: the controllers' set points go to ManiSkill's PD."""
        for _ in range(n):
            self._previous_q = self._robot_qpos()[self._joint_order]
            self._steps += 1
            t = self.time_s
            arm_q, _ = self.arm.sample(t)
            finger, _ = self.hand.sample(t)
            _, _, _, _, info = self.env.step(np.concatenate([arm_q, [gripper_action(finger[0])]]).astype(np.float32))
            self._success = bool(info["success"][0])

    def success(self) -> bool:
        """ManiSkill's verdict (info["success"]) after the last step."""
        return self._success

    def snapshot(self) -> SceneState:
        """The Panda's state now: 7 arm joints and 2 fingers (rad, m), as /joint_states carries it.
        Velocity is the change over the last control step, as a driver differentiates its encoders:
        SAPIEN's own joint velocities of fingers pressed on an object are 10-50x what they move."""
        robot = self.env.agent.robot
        q = self._robot_qpos()[self._joint_order]
        dq = np.zeros_like(q) if self._previous_q is None else (q - self._previous_q) * CONTROL_HZ
        effort = robot.get_qf()[0].cpu().numpy().astype(float)[self._joint_order]
        return SceneState(self.time_s, franka.ARM_JOINTS + franka.FINGER_JOINTS, q, dq, effort, self._object_poses())

    def _world_to_base(self) -> np.ndarray:
        """(4, 4) ManiSkill's world -> the robot base frame (panda_link0): our frame for everything."""
        return invert(self.env.agent.robot.pose.sp.to_transformation_matrix())

    def _object_poses(self) -> np.ndarray:
        """(N, 7) x, y, z (m), qx, qy, qz, qw of the task's props, in the robot base frame."""
        world_to_base = self._world_to_base()
        rows = []
        for name in self.task.actors:
            position, quaternion = matrix_pose(world_to_base @ getattr(self.env.unwrapped, name).pose.sp.to_transformation_matrix())
            rows.append(np.concatenate([position, quaternion]))
        return np.array(rows).reshape(-1, 7)

    def frames(self) -> dict[str, Frame]:
        """Every camera now: rgb (H, W, 3) uint8, depth (H, W) float32 m (NaN: no return), K and
        pose (base <- optical) from SAPIEN's camera parameters."""
        env = self.env
        env.scene.update_render(update_sensors=True, update_human_render_cameras=False)
        for sensor in env._sensors.values():
            sensor.capture()
        world_to_base = self._world_to_base()
        frames = {}
        for spec in self.specs:
            sensor = env._sensors[spec.name]
            images, params = sensor.get_obs(rgb=True, depth=True), sensor.get_params()
            depth = images["depth"][0, :, :, 0].cpu().numpy().astype(np.float32) / 1000.0  # int16 mm
            depth[depth <= 0] = np.nan
            camera_to_world = np.eye(4)
            camera_to_world[:3] = params["extrinsic_cv"][0].cpu().numpy()  # world -> optical
            pose = world_to_base @ np.linalg.inv(camera_to_world)
            frames[spec.name] = Frame(spec.name, images["rgb"][0].cpu().numpy().astype(np.uint8), depth,
                                      params["intrinsic_cv"][0].cpu().numpy().astype(float), pose, self.time_s)
        return frames

    def episode(self, success: bool | None = None) -> dict:
        """The /sim/episode message (msg_schemas/sim_episode.schema.json)."""
        return {
            "task": self.task_name, "variation": 0, "seed": self.seed, "description": self.task.description,
            "descriptions": [self.task.description], "bodies": [dict(b) for b in self.task.bodies],
            "info": {"world": "maniskill", "env_id": self.task.env_id},
            "success": self._success if success is None else bool(success),
            "start_stamp": self.start_s, "stamp": self.time_s,
        }

    def close(self) -> None:
        self.env.close()
