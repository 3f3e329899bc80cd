"""A low cabinet of three side-by-side drawers (left, middle, right as seen from the robot), each
on a prismatic joint with a vertical fin handle that a top-down grasp can hold.

Cabinet frame: origin at the centre of its footprint on the table, x pointing out of the back
(away from the robot when it faces it), so a drawer opens along -x; the drawer joint value is
how far it is out, m (0 closed .. TRAVEL_M). The cabinet is one static multibody; its drawers do
not collide with it (pybullet's default for one multibody), only with everything else.
"""
from __future__ import annotations

import numpy as np
import pybullet as pb

from rvt_ros.sim.tasks.base import Body, ObjectState
from rvt_ros.sim.tasks.grasps import yaw_of
from rvt_ros.sim.tasks.props import Link, articulated, in_frame

DRAWERS = ("left", "middle", "right")
#: Drawer box (outer), m: depth along x, width along y, wall height; wall thickness.
DRAWER_DEPTH_M = 0.17
DRAWER_WIDTH_M = 0.12
DRAWER_HEIGHT_M = 0.07
WALL_M = 0.01
#: Cabinet outer size, m.
CABINET_DEPTH_M = 0.18
CABINET_WIDTH_M = 3 * DRAWER_WIDTH_M + 4 * WALL_M
CABINET_HEIGHT_M = DRAWER_HEIGHT_M + 2 * WALL_M
TRAVEL_M = 0.16
#: The fin handle: how far it stands out of the drawer front, its thickness (across the fingers) and height, m.
HANDLE_OUT_M = 0.04
HANDLE_THICK_M = 0.016
HANDLE_HEIGHT_M = 0.03
#: Friction that holds a drawer where it was left, N.
DRAWER_FRICTION_N = 3.0


def drawer_y(k: int) -> float:
    """Local y of drawer k's centre: left (k=0) is +y (the robot's left when the cabinet faces it)."""
    return (1 - k) * (DRAWER_WIDTH_M + WALL_M)


def _drawer_link(k: int) -> Link:
    d, w, h, t = DRAWER_DEPTH_M / 2, DRAWER_WIDTH_M / 2, DRAWER_HEIGHT_M, WALL_M / 2
    parts = [
        ((d, w, t), (0, 0, t)),  # floor
        ((t, w, h / 2), (-d + t, 0, h / 2)),  # front
        ((t, w, h / 2), (d - t, 0, h / 2)),  # back
        ((d, t, h / 2), (0, w - t, h / 2)),  # sides
        ((d, t, h / 2), (0, -w + t, h / 2)),
        # the fin handle, out of the front, near its top
        ((HANDLE_OUT_M / 2, HANDLE_THICK_M / 2, HANDLE_HEIGHT_M / 2),
         (-d - HANDLE_OUT_M / 2, 0, h - HANDLE_HEIGHT_M / 2)),
    ]
    return Link(
        f"drawer_{DRAWERS[k]}", parts, position=(-(CABINET_DEPTH_M - DRAWER_DEPTH_M) / 2, drawer_y(k), WALL_M),
        joint=pb.JOINT_PRISMATIC, axis=(-1.0, 0.0, 0.0), mass_kg=0.2, rgb=(0.85, 0.85, 0.8),
        limits=(0.0, TRAVEL_M), friction_n=DRAWER_FRICTION_N, damping=2.0,
    )


def build_cabinet(client: int, position_xy, yaw_rad: float, name: str = "cabinet") -> Body:
    """The cabinet standing on the table at (x, y) with yaw; its joints "<name>/drawer_<side>"."""
    hd, hw, hh = CABINET_DEPTH_M / 2, CABINET_WIDTH_M / 2, CABINET_HEIGHT_M / 2
    base = [((hd, hw, hh), (0, 0, hh))]
    body, joints = articulated(
        client, base, [_drawer_link(k) for k in range(3)], [position_xy[0], position_xy[1], 0.0], yaw_rad,
        base_rgb=(0.45, 0.3, 0.2),
    )
    size = [CABINET_DEPTH_M, CABINET_WIDTH_M, CABINET_HEIGHT_M]
    return Body(name, "cabinet", body, tuple(f"{name}/drawer_{s}" for s in DRAWERS), tuple(joints), attrs={"size_m": size})


def cabinet_pose(state: ObjectState, name: str = "cabinet") -> tuple[np.ndarray, float]:
    """The cabinet origin (3,) m and yaw, rad."""
    pos, quat = state.poses[name]
    return np.asarray(pos, dtype=float), yaw_of(quat)


def drawer_opening(state: ObjectState, k: int, name: str = "cabinet") -> float:
    return float(state.joints[f"{name}/drawer_{DRAWERS[k]}"])


def drawer_local(k: int, opening_m: float, local) -> np.ndarray:
    """A point in drawer k's frame (its centre bottom, floor level 0) -> cabinet frame."""
    x0 = -(CABINET_DEPTH_M - DRAWER_DEPTH_M) / 2 - opening_m
    return np.array([x0 + local[0], drawer_y(k) + local[1], WALL_M + local[2]])


def handle_position(state: ObjectState, k: int, name: str = "cabinet") -> np.ndarray:
    """World position (3,) m of the middle of drawer k's fin handle, where the fingers close."""
    pos, yaw = cabinet_pose(state, name)
    local = drawer_local(k, drawer_opening(state, k, name),
                         (-DRAWER_DEPTH_M / 2 - HANDLE_OUT_M / 2, 0.0, DRAWER_HEIGHT_M - HANDLE_HEIGHT_M / 2))
    return in_frame(pos, yaw, local)


def pull_direction(state: ObjectState, name: str = "cabinet") -> np.ndarray:
    """World unit vector (3,) a drawer moves along as it opens."""
    _, yaw = cabinet_pose(state, name)
    return np.array([-np.cos(yaw), -np.sin(yaw), 0.0])


def facing_yaw(x: float, y: float) -> float:
    """The yaw that turns the cabinet's front (-x) toward the robot base at the origin."""
    return float(np.arctan2(y, x))


def clear_of_cabinet(xy, cabinet_xy, yaw_rad: float, radius_m: float, margin_m: float = 0.03) -> bool:
    """True when a footprint (centre xy, radius) stays out of the cabinet and of the space its
    drawers and handles sweep when fully open, with a margin, m."""
    d = np.asarray(xy, dtype=float) - np.asarray(cabinet_xy, dtype=float)
    c, s = np.cos(yaw_rad), np.sin(yaw_rad)
    lx, ly = c * d[0] + s * d[1], -s * d[0] + c * d[1]
    r = radius_m + margin_m
    x_lo = -CABINET_DEPTH_M / 2 - TRAVEL_M - HANDLE_OUT_M - r
    return not (x_lo <= lx <= CABINET_DEPTH_M / 2 + r and abs(ly) <= CABINET_WIDTH_M / 2 + r)
