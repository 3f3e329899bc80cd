"""Test helper (not a test): analytic RGB-D cameras looking at boxes on a table, with exact answers.

Ray casting of axis-aligned boxes (slab method) through a plain pinhole camera, so a fused cloud
can be checked against the boxes' true geometry.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from rvt_ros.perception.fusion import CameraFrame


@dataclass
class Box:
    center: tuple[float, float, float]
    half: tuple[float, float, float]
    color: tuple[int, int, int]  # rgb8


TABLE = Box((0.5, 0.0, -0.02), (0.6, 0.6, 0.02), (120, 120, 120))  # top surface at z = 0


def look_at(eye, target, up=(0.0, 0.0, 1.0)) -> np.ndarray:
    """(4, 4) base <- optical pose of a camera at `eye` looking at `target` (z forward, x right, y down)."""
    eye, target, up = (np.asarray(a, dtype=float) for a in (eye, target, up))
    z = target - eye
    z /= np.linalg.norm(z)
    x = np.cross(z, up)
    if np.linalg.norm(x) < 1e-6:  # looking straight along up: pick any right vector
        x = np.cross(z, [1.0, 0.0, 0.0])
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    pose = np.eye(4)
    pose[:3, :3] = np.column_stack([x, y, z])
    pose[:3, 3] = eye
    return pose


def intrinsics(size: int = 64, fov_deg: float = 60.0) -> np.ndarray:
    f = size / 2 / np.tan(np.radians(fov_deg) / 2)
    c = (size - 1) / 2
    return np.array([[f, 0, c], [0, f, c], [0, 0, 1.0]])


def render_rgbd(boxes: list[Box], K: np.ndarray, pose: np.ndarray, size: int) -> tuple[np.ndarray, np.ndarray]:
    """-> rgb (size, size, 3) uint8, depth (size, size) float32 metres along optical z, NaN = no hit."""
    cols, rows = np.meshgrid(np.arange(size, dtype=float), np.arange(size, dtype=float))
    rays_opt = np.stack([(cols - K[0, 2]) / K[0, 0], (rows - K[1, 2]) / K[1, 1], np.ones_like(cols)], -1)  # z = 1
    rays = rays_opt @ pose[:3, :3].T
    origin = pose[:3, 3]
    best = np.full((size, size), np.inf)
    rgb = np.zeros((size, size, 3), np.uint8)
    with np.errstate(divide="ignore", invalid="ignore"):
        for box in boxes:
            lo = np.asarray(box.center) - box.half
            hi = np.asarray(box.center) + box.half
            t1 = (lo - origin) / rays
            t2 = (hi - origin) / rays
            t_near = np.nanmax(np.minimum(t1, t2), axis=-1)
            t_far = np.nanmin(np.maximum(t1, t2), axis=-1)
            hit = (t_near <= t_far) & (t_near > 0) & (t_near < best)
            best[hit] = t_near[hit]
            rgb[hit] = box.color
    depth = np.where(np.isfinite(best), best, np.nan).astype(np.float32)  # ray has optical z = 1: t is depth
    return rgb, depth


#: Four cameras roughly like the sim's: front, two shoulders, and one above ("wrist").
CAMERA_EYES = {
    "front": ((1.35, 0.0, 0.55), (0.5, 0.0, 0.05)),
    "left_shoulder": ((0.2, 0.55, 0.65), (0.55, 0.0, 0.0)),
    "right_shoulder": ((0.2, -0.55, 0.65), (0.55, 0.0, 0.0)),
    "wrist": ((0.55, 0.02, 0.75), (0.55, 0.0, 0.0)),
}


def camera_frames(boxes: list[Box], names=tuple(CAMERA_EYES), size: int = 64, stamp: float = 1.0, millimetres: bool = False) -> list[CameraFrame]:
    frames = []
    for name in names:
        eye, target = CAMERA_EYES[name]
        K, pose = intrinsics(size), look_at(eye, target)
        rgb, depth = render_rgbd(boxes, K, pose, size)
        if millimetres:
            depth = np.where(np.isfinite(depth), np.round(depth * 1000), 0).astype(np.uint16)
        frames.append(CameraFrame(name, stamp, rgb, depth, K, pose))
    return frames
