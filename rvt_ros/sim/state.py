"""One snapshot of the simulated robot and its task (no physics engine here: the pybullet world,
its camera mirror and the ManiSkill world share it)."""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np


@dataclass
class SceneState:
    """One snapshot of everything that moves: the content of /joint_states, /sim/object_poses and
    /sim/object_joints of one stamp.

    time_s: sim time, s. joint_names (9,); joint_position/velocity/effort (9,) rad|m, /s, N m|N.
    object_poses (N, 7): x, y, z (m), qx, qy, qz, qw per task body, in TaskScene.bodies order.
    object_joint_names (M,) "<body>/<joint>"; object_joint_position (M,), object_joint_velocity (M,).
    """

    time_s: float
    joint_names: tuple[str, ...]
    joint_position: np.ndarray
    joint_velocity: np.ndarray
    joint_effort: np.ndarray
    object_poses: np.ndarray
    object_joint_names: tuple[str, ...] = ()
    object_joint_position: np.ndarray = field(default_factory=lambda: np.zeros(0))
    object_joint_velocity: np.ndarray = field(default_factory=lambda: np.zeros(0))

    def joint_dict(self) -> dict[str, float]:
        return dict(zip(self.joint_names, map(float, self.joint_position)))
