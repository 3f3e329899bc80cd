"""Rigid transforms, one implementation for every layer: (4, 4) homogeneous matrices <-> position
(3,) m + quaternion (4,) x y z w (scipy's order, REP 103), from plain arrays or from a pose message
(rclpy or rosbags geometry_msgs/Pose: anything with .position.x.. and .orientation.x..w)."""
from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation


def pose_matrix(position, quaternion_xyzw) -> np.ndarray:
    """position (3,) m, quaternion (4,) x y z w -> (4, 4) homogeneous transform."""
    T = np.eye(4)
    T[:3, :3] = Rotation.from_quat(np.asarray(quaternion_xyzw, dtype=float)).as_matrix()
    T[:3, 3] = np.asarray(position, dtype=float)
    return T


def matrix_pose(T: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(4, 4) -> position (3,) m, quaternion (4,) x y z w (w >= 0)."""
    T = np.asarray(T, dtype=float)
    q = Rotation.from_matrix(T[:3, :3]).as_quat()
    return T[:3, 3].copy(), (q if q[3] >= 0 else -q)


def pose_message_matrix(pose) -> np.ndarray:
    """A geometry_msgs/Pose (rclpy or rosbags) -> (4, 4) transform."""
    p, q = pose.position, pose.orientation
    return pose_matrix((p.x, p.y, p.z), (q.x, q.y, q.z, q.w))


def invert(T: np.ndarray) -> np.ndarray:
    """Inverse of a rigid (4, 4) transform."""
    R, t = T[:3, :3], T[:3, 3]
    out = np.eye(4)
    out[:3, :3] = R.T
    out[:3, 3] = -R.T @ t
    return out
