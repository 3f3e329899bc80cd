"""Action validation before anything moves: finite numbers, a unit quaternion, the workspace (with a
margin), per-keyframe jump caps, and planned trajectories inside the Franka joint limits.

Every check raises SafetyError(reason); the executor turns the reason into a failed status.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from scipy.spatial.transform import Rotation

from rvt_ros.core import franka
from rvt_ros.core.workspace import Workspace


class SafetyError(ValueError):
    """An action or plan that must not be executed; `reason` says why."""

    def __init__(self, reason: str):
        super().__init__(reason)
        self.reason = reason


@dataclass
class SafetyConfig:
    """workspace + margin_m: targets must lie in the cube grown by the margin (m).
    max_translation_m / max_rotation_deg: caps on one keyframe's change of the tool pose.
    min_height_m: the grasp point may not go below this height (the table top is z = 0)."""

    workspace: Workspace = field(default_factory=Workspace.sim_table)
    margin_m: float = 0.05
    max_translation_m: float = 0.6
    max_rotation_deg: float = 180.0
    min_height_m: float = -0.005


def check_target(position, quaternion_xyzw, current_position, current_quaternion_xyzw, cfg: SafetyConfig) -> np.ndarray:
    """Validate a target tool pose against the config; returns the normalized quaternion (4,)."""
    p = np.asarray(position, dtype=float)
    q = np.asarray(quaternion_xyzw, dtype=float)
    if p.shape != (3,) or q.shape != (4,):
        raise SafetyError(f"position must have 3 values and quaternion 4, got {p.size} and {q.size}")
    if not (np.all(np.isfinite(p)) and np.all(np.isfinite(q))):
        raise SafetyError("action has NaN or infinite values")
    n = float(np.linalg.norm(q))
    if not 0.9 < n < 1.1:
        raise SafetyError(f"quaternion norm is {n:.3f}, not 1")
    q = q / n
    if not cfg.workspace.contains(p[None], cfg.margin_m)[0]:
        lo, hi = cfg.workspace.lower - cfg.margin_m, cfg.workspace.upper + cfg.margin_m
        raise SafetyError(
            f"target {np.round(p, 3).tolist()} is outside the workspace {np.round(lo, 3).tolist()}..{np.round(hi, 3).tolist()} m"
        )
    if p[2] < cfg.min_height_m:
        raise SafetyError(f"target height {p[2]:.3f} m is below the table (min {cfg.min_height_m} m)")
    if current_position is not None:
        jump = float(np.linalg.norm(p - np.asarray(current_position, dtype=float)))
        if jump > cfg.max_translation_m:
            raise SafetyError(f"translation jump {jump:.3f} m exceeds the cap {cfg.max_translation_m} m")
        rot = float(np.degrees((Rotation.from_quat(q) * Rotation.from_quat(current_quaternion_xyzw).inv()).magnitude()))
        if rot > cfg.max_rotation_deg:
            raise SafetyError(f"rotation jump {rot:.1f} deg exceeds the cap {cfg.max_rotation_deg} deg")
    return q


def check_trajectory(positions: np.ndarray, velocities: np.ndarray) -> None:
    """(N,7) rad, rad/s: every point inside the Franka position limits and under the speed limits."""
    pos, vel = np.asarray(positions), np.asarray(velocities)
    if not (np.all(np.isfinite(pos)) and np.all(np.isfinite(vel))):
        raise SafetyError("planned trajectory has NaN values")
    below, above = pos < franka.Q_MIN - 1e-6, pos > franka.Q_MAX + 1e-6
    if np.any(below | above):
        j = int(np.argmax(np.any(below | above, axis=0)))
        raise SafetyError(f"planned trajectory leaves the limits of {franka.ARM_JOINTS[j]}")
    over = np.abs(vel) > franka.DQ_MAX * 1.001
    if np.any(over):
        j = int(np.argmax(np.any(over, axis=0)))
        raise SafetyError(f"planned trajectory exceeds the speed limit of {franka.ARM_JOINTS[j]}")
