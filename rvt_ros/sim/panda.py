"""The Franka Panda in a pybullet client: loading, the finger gear constraint, real limits, state.

The robot base (panda_link0) sits at the world origin, fixed, on the table top (z = 0).
All joint values are SI (rad, m); the arm's limits are the real Franka ones from
rvt_ros.core.franka, not the looser ones in pybullet_data's URDF.
"""
from __future__ import annotations

import hashlib
import os
import re
import tempfile
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pybullet as pb

from rvt_ros.core import franka
from rvt_ros.core.transforms import pose_matrix

#: Every joint /joint_states reports, in this order: the 7 arm joints, then the 2 fingers.
JOINT_NAMES = franka.ARM_JOINTS + franka.FINGER_JOINTS

#: Position-control gains of pybullet's joint motors (dimensionless, pybullet's ERP-style gains).
ARM_POSITION_GAIN = 0.3
ARM_VELOCITY_GAIN = 1.0
FINGER_POSITION_GAIN = 0.2


#: Robot looks: "simple" renders the links (not the fingers) with their collision meshes (~100x fewer
#: triangles: TinyRenderer is ~6x faster and 128 px images look the same); "full" uses the
#: detailed visual meshes. Kinematics and collisions are identical either way. The physics world
#: and every mirror must use the same choice so that their images agree.
ROBOT_VISUALS = ("simple", "full")


def render_urdf_path(visual: str = "simple") -> Path:
    """The Panda URDF for `visual` ("simple" or "full"). "simple" is generated once per machine
    from pybullet_data's panda.urdf (the links' visual meshes, all but the small finger mesh,
    replaced by their collision meshes; absolute mesh paths) into a per-user temp folder, written atomically."""
    if visual not in ROBOT_VISUALS:
        raise ValueError(f"robot visual {visual!r} not in {ROBOT_VISUALS}")
    src = franka.urdf_path()
    if visual == "full":
        return src
    text = src.read_text()
    meshes = src.parent / "meshes"
    text = re.sub(
        r"<visual>.*?</visual>",
        # The fingers' visual mesh is small (624 triangles) and their hull looks wrong: keep it.
        lambda m: m.group(0) if "finger.obj" in m.group(0) else m.group(0).replace(
            "package://meshes/visual/", "package://meshes/collision/"
        ),
        text,
        flags=re.S,
    )
    text = text.replace("package://meshes/", f"{meshes}/")
    digest = hashlib.sha1(text.encode()).hexdigest()[:12]
    folder = Path(tempfile.gettempdir()) / f"rvt_ros_{os.getuid()}"
    path = folder / f"panda_simple_{digest}.urdf"
    if not path.exists():
        folder.mkdir(parents=True, exist_ok=True)
        tmp = folder / f".{path.name}.{os.getpid()}"
        tmp.write_text(text)
        os.replace(tmp, path)  # atomic: concurrent processes never read half a file
    return path


@dataclass
class JointStates:
    """Joint state of the Panda: names (9,), position (9,) rad/m, velocity (9,) rad/s or m/s,
    effort (9,) N m or N (the motor torque/force pybullet applied in the last step)."""

    names: tuple[str, ...]
    position: np.ndarray
    velocity: np.ndarray
    effort: np.ndarray


class Panda:
    """A Panda loaded into pybullet client `client` (an int from pb.connect).

    `physics=True` adds the gear constraint that couples the fingers (the URDF's mimic tag is
    ignored by pybullet; without it grasps slip), motor limits and self-collision. A render-only
    mirror uses physics=False: it is only ever posed with set_joint_positions(). `visual`: see
    ROBOT_VISUALS.
    """

    def __init__(
        self, client: int, physics: bool = True, grip_force_n: float = franka.GRIP_FORCE_N, visual: str = "simple"
    ):
        self.client = client
        self.visual = visual
        if not 0 < grip_force_n <= franka.GRIP_FORCE_N:
            raise ValueError(f"grip force {grip_force_n} N not in (0, {franka.GRIP_FORCE_N}] N")
        #: The hand controller's force limit: each finger pushes with at most this, N.
        self.grip_force_n = float(grip_force_n)
        flags = pb.URDF_USE_SELF_COLLISION | pb.URDF_USE_SELF_COLLISION_EXCLUDE_ALL_PARENTS if physics else 0
        self.body = pb.loadURDF(
            str(render_urdf_path(visual)), basePosition=[0, 0, 0], useFixedBase=True, flags=flags, physicsClientId=client
        )
        self.joint_index: dict[str, int] = {}
        self.link_index: dict[str, int] = {franka.BASE_FRAME: -1}
        for j in range(pb.getNumJoints(self.body, physicsClientId=client)):
            info = pb.getJointInfo(self.body, j, physicsClientId=client)
            self.joint_index[info[1].decode()] = j
            self.link_index[info[12].decode()] = j
        self.arm = [self.joint_index[n] for n in franka.ARM_JOINTS]
        self.fingers = [self.joint_index[n] for n in franka.FINGER_JOINTS]
        self.indices = self.arm + self.fingers
        lower = np.concatenate([franka.Q_MIN, [franka.FINGER_MIN_M] * 2])
        upper = np.concatenate([franka.Q_MAX, [franka.FINGER_MAX_M] * 2])
        for j, lo, hi in zip(self.indices, lower, upper):
            # The real limits, so physics itself never leaves them (pybullet's limits are soft).
            pb.changeDynamics(self.body, j, jointLowerLimit=lo, jointUpperLimit=hi, physicsClientId=client)
        # maxJointVelocity is one value for the whole multibody in pybullet: the fastest joint's.
        # Per-joint speeds are the controller's job (it rejects trajectories beyond DQ_MAX).
        pb.changeDynamics(self.body, -1, maxJointVelocity=float(franka.DQ_MAX.max()), physicsClientId=client)
        if physics:
            for j in self.indices:
                pb.changeDynamics(self.body, j, linearDamping=0, angularDamping=0, physicsClientId=client)
            gear = pb.createConstraint(
                self.body, self.fingers[0], self.body, self.fingers[1], pb.JOINT_GEAR, [1, 0, 0], [0, 0, 0], [0, 0, 0],
                physicsClientId=client,
            )
            pb.changeConstraint(gear, gearRatio=-1, erp=0.1, maxForce=50, physicsClientId=client)
            # The two fingers are siblings, not parent/child: closed, their meshes touch and jitter.
            pb.setCollisionFilterPair(
                self.body, self.body, self.fingers[0], self.fingers[1], 0, physicsClientId=client
            )
        self.set_joint_positions(franka.Q_READY, franka.FINGER_MAX_M)

    def set_joint_positions(self, q_arm: np.ndarray, finger_m: float | np.ndarray) -> None:
        """Teleport: arm q (7,) rad and each finger (scalar or (2,)) m, at zero velocity.
        Also sets the motor targets there, so a physics world holds the new pose."""
        fingers = np.broadcast_to(np.asarray(finger_m, dtype=float), (2,))
        q = np.concatenate([np.asarray(q_arm, dtype=float), fingers])
        for j, v in zip(self.indices, q):
            pb.resetJointState(self.body, j, float(v), 0.0, physicsClientId=self.client)
        self.command(q[:7], float(fingers.mean()))

    def set_all_joints(self, positions: dict[str, float]) -> None:
        """Teleport any subset of joints given by name -> position (render mirrors)."""
        for name, v in positions.items():
            j = self.joint_index.get(name)
            if j is not None:
                pb.resetJointState(self.body, j, float(v), 0.0, physicsClientId=self.client)

    def command(self, q_arm: np.ndarray, finger_m: float, dq_arm: np.ndarray | None = None) -> None:
        """Motor targets for one physics step: arm (7,) rad (optionally velocity (7,) rad/s) with the
        real torque limits, each finger `finger_m` metres with at most grip_force_n."""
        q_arm = np.clip(np.asarray(q_arm, dtype=float), franka.Q_MIN, franka.Q_MAX)
        dq = np.zeros(7) if dq_arm is None else np.asarray(dq_arm, dtype=float)
        pb.setJointMotorControlArray(
            self.body, self.arm, pb.POSITION_CONTROL, targetPositions=q_arm.tolist(), targetVelocities=dq.tolist(),
            forces=franka.TAU_MAX.tolist(), positionGains=[ARM_POSITION_GAIN] * 7,
            velocityGains=[ARM_VELOCITY_GAIN] * 7, physicsClientId=self.client,
        )
        finger = float(np.clip(finger_m, franka.FINGER_MIN_M, franka.FINGER_MAX_M))
        pb.setJointMotorControlArray(
            self.body, self.fingers, pb.POSITION_CONTROL, targetPositions=[finger, finger],
            forces=[self.grip_force_n] * 2, positionGains=[FINGER_POSITION_GAIN] * 2, physicsClientId=self.client,
        )

    def joint_states(self) -> JointStates:
        states = pb.getJointStates(self.body, self.indices, physicsClientId=self.client)
        return JointStates(
            names=JOINT_NAMES,
            position=np.array([s[0] for s in states]),
            velocity=np.array([s[1] for s in states]),
            effort=np.array([s[3] for s in states]),
        )

    def link_pose(self, link: str) -> np.ndarray:
        """(4, 4) base <- link frame (the URDF link frame, not its centre of mass)."""
        j = self.link_index[link]
        if j < 0:
            pos, quat = pb.getBasePositionAndOrientation(self.body, physicsClientId=self.client)
        else:
            pos, quat = pb.getLinkState(self.body, j, computeForwardKinematics=True, physicsClientId=self.client)[4:6]
        return pose_matrix(pos, quat)
