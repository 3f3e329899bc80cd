"""Back-projection of one depth image into the robot base frame."""
from __future__ import annotations

import numpy as np


def depth_in_metres(depth: np.ndarray) -> np.ndarray:
    """32FC1 metres (NaN = no return) or 16UC1 millimetres (0 = no return) -> float32 metres, NaN = none."""
    if depth.dtype == np.uint16:
        metres = depth.astype(np.float32) * 1e-3
        metres[depth == 0] = np.nan
        return metres
    metres = np.asarray(depth, dtype=np.float32).copy()
    metres[~(metres > 0)] = np.nan  # NaN, zero and negative depths are all "no return"
    return metres


def depth_to_points(depth: np.ndarray, K: np.ndarray, pose: np.ndarray) -> np.ndarray:
    """Plain pinhole back-projection.

    depth: (H, W) float32 metres (NaN = no return) or uint16 millimetres (0 = no return).
    K: (3, 3) intrinsics, pixel (col, row) = (0, 0) at the centre of the first pixel.
    pose: (4, 4) base <- optical-frame transform (optical: z forward, x right, y down).
    Returns (H, W, 3) float32 points in the base frame, metres; NaN where there is no return.
    """
    z = depth_in_metres(depth)
    h, w = z.shape
    cols, rows = np.meshgrid(np.arange(w, dtype=np.float32), np.arange(h, dtype=np.float32))
    x = (cols - K[0, 2]) / K[0, 0] * z
    y = (rows - K[1, 2]) / K[1, 1] * z
    optical = np.stack([x, y, z], axis=-1)
    return (optical @ np.asarray(pose[:3, :3], np.float32).T + np.asarray(pose[:3, 3], np.float32)).astype(np.float32)
