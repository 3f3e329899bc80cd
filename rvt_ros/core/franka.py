"""Franka Emika Panda facts used by the sim, the IK and the executor: one place, the datasheet's numbers.

The joint limits are the real robot's (Franka "Robot and interface specifications"), tighter than
those in pybullet_data's panda.urdf. The sim enforces the same ones, so a plan that works here is
legal on the robot.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np

ARM_JOINTS = tuple(f"panda_joint{i}" for i in range(1, 8))
FINGER_JOINTS = ("panda_finger_joint1", "panda_finger_joint2")
BASE_FRAME = "panda_link0"
HAND_FRAME = "panda_hand"
#: The grasp point between the fingertips, 0.105 m below panda_hand along its z axis.
TOOL_FRAME = "panda_grasptarget"

#: Joint position limits, rad.
Q_MIN = np.array([-2.8973, -1.7628, -2.8973, -3.0718, -2.8973, -0.0175, -2.8973])
Q_MAX = np.array([2.8973, 1.7628, 2.8973, -0.0698, 2.8973, 3.7525, 2.8973])
#: Joint velocity, acceleration and jerk limits: rad/s, rad/s^2, rad/s^3.
DQ_MAX = np.array([2.1750, 2.1750, 2.1750, 2.1750, 2.6100, 2.6100, 2.6100])
DDQ_MAX = np.array([15.0, 7.5, 10.0, 12.5, 15.0, 20.0, 20.0])
DDDQ_MAX = np.array([7500.0, 3750.0, 5000.0, 6250.0, 7500.0, 10000.0, 10000.0])
#: Joint torque limits, N m.
TAU_MAX = np.array([87.0, 87.0, 87.0, 87.0, 12.0, 12.0, 12.0])

#: Each finger travels 0..0.04 m (gripper width 0..0.08 m) at up to 0.05 m/s per finger.
FINGER_MIN_M = 0.0
FINGER_MAX_M = 0.04
FINGER_SPEED_MPS = 0.05
#: Franka Hand continuous grasping force, N.
GRIP_FORCE_N = 70.0

#: A comfortable "ready" pose above the table: tool pointing down, elbow up.
Q_READY = np.array([0.0, -0.785, 0.0, -2.356, 0.0, 1.571, 0.785])


def urdf_path() -> Path:
    """pybullet_data's franka_panda/panda.urdf (loaded by pybullet and, without meshes, by Pinocchio)."""
    import pybullet_data  # lazy: core imports no pybullet; only the URDF's location needs its data package

    return Path(pybullet_data.getDataPath()) / "franka_panda" / "panda.urdf"


def within_limits(q: np.ndarray, tol: float = 1e-6) -> bool:
    """True if the 7 arm joints q (rad) lie inside the real Franka position limits."""
    q = np.asarray(q, dtype=float)
    return bool(np.all(q >= Q_MIN - tol) and np.all(q <= Q_MAX + tol))
