"""The Franka Hand as a position-controlled pair of fingers behind a force-limited controller.

Open/close are position goals on the hand controller (both finger joints, one point at the time
the travel takes at the finger speed). The controller (the sim's, or the real hand's) limits the
grip force, so a closing hand stops on the object. "Grasped" = the fingers have stopped and the
width is above a small epsilon (they closed on something, not on each other).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from rvt_ros.core import franka


@dataclass
class GripperConfig:
    """speed_scale of FINGER_SPEED_MPS; grasp_epsilon_m: a width (both fingers) above this after
    stopping means an object is held; still_mps: finger speed taken as stopped."""

    speed_scale: float = 0.9
    grasp_epsilon_m: float = 0.004
    still_mps: float = 0.002


def command(open_: bool, finger_now_m: float, cfg: GripperConfig | None = None, last_target_m: float | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Hand goal -> times_s (1,) and positions (1, 2) m for panda_finger_joint1/2.

    The travel is timed from the measured opening and from the last commanded target, whichever is
    further: after a grasp the fingers rest on the object while the controller's set point is at
    "closed", and the controller times (and speed-checks) the goal from its set point.
    """
    cfg = cfg or GripperConfig()
    target = franka.FINGER_MAX_M if open_ else franka.FINGER_MIN_M
    travel = abs(target - float(finger_now_m))
    if last_target_m is not None:
        travel = max(travel, abs(target - float(last_target_m)))
    t = max(0.05, travel / (franka.FINGER_SPEED_MPS * cfg.speed_scale))
    return np.array([t]), np.full((1, 2), target)


def grasped(finger_m: np.ndarray, finger_speed_mps: np.ndarray, cfg: GripperConfig | None = None) -> bool:
    """Both fingers' positions (2,) m and speeds (2,) m/s -> holding an object."""
    cfg = cfg or GripperConfig()
    width = float(np.sum(finger_m))
    return bool(np.all(np.abs(finger_speed_mps) < cfg.still_mps) and width > cfg.grasp_epsilon_m)
