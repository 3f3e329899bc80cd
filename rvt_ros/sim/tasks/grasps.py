"""Grasp geometry the scripted experts share: top-down tool orientations and yaw symmetry.

The tool frame is panda_grasptarget (same axes as panda_hand): z points out of the fingertips,
the fingers close along y. Orientations are quaternions x, y, z, w in panda_link0.
"""
from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation


def canonical_yaw(yaw_rad: float, symmetry_rad: float = np.pi / 2) -> float:
    """The equivalent yaw in [-symmetry/2, symmetry/2): a box is symmetric under 90 degrees, the
    parallel gripper alone under 180, so experts (and augmentation) pick one representative."""
    return float((yaw_rad + symmetry_rad / 2) % symmetry_rad - symmetry_rad / 2)


def top_down_quaternion(yaw_rad: float) -> np.ndarray:
    """(4,) x,y,z,w of a tool pointing straight down (extrinsic xyz Euler (180 deg, 0, yaw)).
    Its fingers close along (sin yaw, -cos yaw, 0): across the faces of a box whose yaw is
    yaw (mod 90 degrees)."""
    return Rotation.from_euler("xyz", [np.pi, 0.0, yaw_rad]).as_quat()


def yaw_of(quaternion_xyzw) -> float:
    """Rotation about world z of a body standing upright (its extrinsic xyz Euler yaw), rad."""
    return float(Rotation.from_quat(quaternion_xyzw).as_euler("xyz")[2])
