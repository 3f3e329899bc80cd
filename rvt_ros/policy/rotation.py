"""Rotation coding: quaternions (x, y, z, w) <-> extrinsic xyz Euler angles <-> 72 bins per angle.

Convention (docs/architecture.md, "Rotation"): extrinsic ``xyz`` Euler angles as scipy defines them
(R = Rz(yaw) @ Ry(pitch) @ Rx(roll)), in degrees, each coded as
``bin = round((angle + 180) / 5) mod 72`` so that +-180 degrees is one bin centre (bin 0) and
bin b decodes to ``b * 5 - 180`` degrees.

Quantization error is at most half a bin (2.5 degrees) per Euler angle. The three per-angle
errors compose, so the geodesic error of a quaternion -> bins -> quaternion round trip is at most
``BIN_DEG / 2 * sqrt(3)`` (about 4.3 degrees) and typically ~2 degrees; bins -> quaternion -> bins
is exact away from gimbal lock (|pitch| near 90 degrees).
"""
from __future__ import annotations

import numpy as np

NUM_BINS = 72
BIN_DEG = 360.0 / NUM_BINS  # 5 degrees
EULER_SEQUENCE = "xyz"  # scipy lower case = extrinsic


def scipy_rotation():
    """scipy.spatial.transform.Rotation."""
    from scipy.spatial.transform import Rotation  # lazy: the GPU check imports the losses where only torch and numpy are

    return Rotation


def quat_to_euler_deg(quaternion_xyzw) -> np.ndarray:
    """(..., 4) quaternion x, y, z, w -> (..., 3) extrinsic xyz Euler angles, degrees in [-180, 180]."""
    q = np.asarray(quaternion_xyzw, dtype=float)
    return scipy_rotation().from_quat(q.reshape(-1, 4)).as_euler(EULER_SEQUENCE, degrees=True).reshape(q.shape[:-1] + (3,))


def euler_deg_to_quat(euler_deg) -> np.ndarray:
    """(..., 3) extrinsic xyz Euler angles, degrees -> (..., 4) unit quaternion x, y, z, w with w >= 0."""
    e = np.asarray(euler_deg, dtype=float)
    q = scipy_rotation().from_euler(EULER_SEQUENCE, e.reshape(-1, 3), degrees=True).as_quat()
    q = np.where(q[:, 3:4] < 0, -q, q)  # one of the two equal quaternions, so outputs compare directly
    return q.reshape(e.shape[:-1] + (4,))


def angle_to_bin(angle_deg) -> np.ndarray:
    """Angles in degrees (any range) -> int64 bins in [0, 72)."""
    a = np.asarray(angle_deg, dtype=float)
    return (np.round((a + 180.0) / BIN_DEG).astype(np.int64)) % NUM_BINS


def bin_to_angle(bins) -> np.ndarray:
    """Bins in [0, 72) -> bin-centre angles in degrees, in [-180, 175]."""
    b = np.asarray(bins)
    if np.any((b < 0) | (b >= NUM_BINS)):
        raise ValueError(f"rotation bins must be in [0, {NUM_BINS}), got {b}")
    return b.astype(float) * BIN_DEG - 180.0


def quat_to_bins(quaternion_xyzw) -> np.ndarray:
    """(..., 4) quaternion x, y, z, w -> (..., 3) int64 bins (roll, pitch, yaw)."""
    return angle_to_bin(quat_to_euler_deg(quaternion_xyzw))


def bins_to_quat(bins) -> np.ndarray:
    """(..., 3) bins (roll, pitch, yaw) -> (..., 4) quaternion x, y, z, w (w >= 0)."""
    return euler_deg_to_quat(bin_to_angle(bins))


def geodesic_deg(q1_xyzw, q2_xyzw) -> np.ndarray:
    """Angle of the rotation between two orientations, degrees in [0, 180]. Shapes (..., 4)."""
    q1 = np.asarray(q1_xyzw, dtype=float)
    q2 = np.asarray(q2_xyzw, dtype=float)
    r = scipy_rotation().from_quat(q1.reshape(-1, 4)).inv() * scipy_rotation().from_quat(q2.reshape(-1, 4))
    return np.degrees(r.magnitude()).reshape(np.broadcast_shapes(q1.shape, q2.shape)[:-1])


def flip_about_tool_z(quaternion_xyzw) -> np.ndarray:
    """The same parallel-gripper pose turned 180 degrees about its own approach (tool z) axis."""
    q = np.asarray(quaternion_xyzw, dtype=float)
    r = scipy_rotation().from_quat(q.reshape(-1, 4)) * scipy_rotation().from_euler("z", 180.0, degrees=True)
    return r.as_quat().reshape(q.shape)


def canonicalize_yaw(quaternion_xyzw) -> np.ndarray:
    """Pick one of the two equivalent poses of a symmetric parallel gripper.

    A parallel gripper looks the same after a 180-degree turn about its approach axis (tool z), so
    a demonstration could label either pose. Of ``q`` and ``q * Rz(180)`` this returns the one whose
    Euler yaw (extrinsic z angle) has the smaller magnitude; for a top-down grasp that means yaw in
    [-90, 90]. Ties keep the input. Shapes (..., 4) -> (..., 4), w >= 0.
    """
    q = np.asarray(quaternion_xyzw, dtype=float).reshape(-1, 4)
    flipped = flip_about_tool_z(q)
    yaw = np.abs(quat_to_euler_deg(q)[:, 2])
    yaw_flipped = np.abs(quat_to_euler_deg(flipped)[:, 2])
    out = np.where((yaw_flipped < yaw - 1e-9)[:, None], flipped, q)
    out = np.where(out[:, 3:4] < 0, -out, out)
    return out.reshape(np.asarray(quaternion_xyzw).shape)
