"""Geometric paths of the tool: straight Cartesian lines solved by dense IK, and tool-path tracing.

A line is interpolated in position (linear) and rotation (slerp), solved point by point with each
IK seeded from the previous solution, and accepted only if consecutive solutions are close (no
branch switch mid-line) and the joints stay clear of their limits.
"""
from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation, Slerp

from rvt_ros.control.ik import IKError, PandaIK
from rvt_ros.core import franka


class PathError(RuntimeError):
    """No acceptable path; `str()` is the reason."""


def cartesian_line(
    ik: PandaIK,
    q_start: np.ndarray,
    position,
    quaternion_xyzw,
    step_m: float = 0.005,
    step_deg: float = 2.0,
    max_joint_step_rad: float = 0.1,
    collision_every: int = 4,
    max_halvings: int = 3,
) -> np.ndarray:
    """Joint waypoints (M,7) rad moving the tool in a straight line from FK(q_start) to the target.

    Steps are at most step_m of translation and step_deg of rotation. A step whose solutions differ
    by more than max_joint_step_rad is halved, up to max_halvings times: near a singularity the
    joints move fast but continuously, and the jump shrinks with the step; a branch switch keeps
    its jump. Raises PathError if a point is unreachable, if a jump remains after the halvings (the
    joints would not follow the line between the points), or if the arm collides with itself
    (checked every collision_every points and at the end: neighbours are at most a few cm apart,
    well inside the capsules' slack).
    """
    q0 = np.asarray(q_start, dtype=float)
    p0, quat0 = ik.forward(q0)
    p1 = np.asarray(position, dtype=float)
    r0, r1 = Rotation.from_quat(quat0), Rotation.from_quat(np.asarray(quaternion_xyzw, dtype=float))
    dist = float(np.linalg.norm(p1 - p0))
    angle = float(np.degrees((r1 * r0.inv()).magnitude()))
    n = max(1, int(np.ceil(max(dist / step_m, angle / step_deg))))
    slerp = Slerp([0.0, 1.0], Rotation.concatenate([r0, r1]))

    def solve_at(t: float, q_seed: np.ndarray, k: int) -> np.ndarray:
        p, quat = p0 + t * (p1 - p0), slerp(t).as_quat()
        try:
            return ik.solve_local(p, quat, q_seed, check_self_collision=False)
        except IKError:
            # A clamped descent can stall at a joint limit; seeded restarts find the neighbour,
            # and the continuity check still rejects a branch switch.
            try:
                return ik.solve(p, quat, q_seed)
            except IKError as e:
                raise PathError(f"straight line: point {k}/{n} has no IK solution ({e.reason})") from None

    def follow(t0: float, t1: float, q_seed: np.ndarray, k: int, halvings: int) -> list[np.ndarray]:
        """Solutions from t0 (excluded) to t1 (included), each seeded from the one before."""
        q_next = solve_at(t1, q_seed, k)
        jump = float(np.max(np.abs(q_next - q_seed)))
        if jump <= max_joint_step_rad:
            return [q_next]
        if halvings == 0:
            raise PathError(f"straight line: joint jump of {jump:.2f} rad at point {k}/{n}")
        first = follow(t0, (t0 + t1) / 2, q_seed, k, halvings - 1)
        return first + follow((t0 + t1) / 2, t1, first[-1], k, halvings - 1)

    # Each point's IK is seeded from the previous one, with no restarts: a restart could jump branch.
    s = np.linspace(0.0, 1.0, n + 1)
    waypoints = [q0]
    for k in range(1, n + 1):
        waypoints += follow(s[k - 1], s[k], waypoints[-1], k, max_halvings)
        if (k % collision_every == 0 or k == n) and ik.self_collision and ik.self_colliding(waypoints[-1]):
            raise PathError(f"straight line: point {k}/{n} is self-colliding")
    return np.array(waypoints)


def tool_positions(ik: PandaIK, joint_path: np.ndarray) -> np.ndarray:
    """(N,7) rad -> (N,3) m: the tool point along a joint path (for the planned-path marker)."""
    return np.array([ik.tool_pose(q)[:3, 3] for q in joint_path])


def line_deviation_m(points: np.ndarray, a: np.ndarray, b: np.ndarray) -> float:
    """Largest distance (m) of points (N,3) from the segment a-b."""
    ab = np.asarray(b, float) - np.asarray(a, float)
    t = np.clip((points - a) @ ab / max(ab @ ab, 1e-12), 0.0, 1.0)
    return float(np.max(np.linalg.norm(points - (a + t[:, None] * ab), axis=1)))


def within_limits_margin(q: np.ndarray, margin_rad: float = 0.0) -> bool:
    return bool(np.all(q >= franka.Q_MIN + margin_rad) and np.all(q <= franka.Q_MAX - margin_rad))
