"""Time parameterization under the Franka limits, and sampling into trajectory points.

- `time_parameterize(waypoints)`: a dense joint path (a Cartesian line's IK) -> time-optimal
  trajectory under velocity and acceleration limits (toppra, TOPP-RA on a cubic spline).
- `joint_move(q0, q1)`: state-to-state time-optimal move under velocity, acceleration and jerk
  limits (Ruckig).
- `stopping(q, dq, ddq)`: the jerk-limited stop from a moving state (Ruckig, velocity interface).

All return a `JointTrajectory` sampled on a fixed period: arrays, no ROS types (the node builds the
messages).
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import toppra as ta
import toppra.algorithm as algo
import toppra.constraint as constraint
from ruckig import ControlInterface, InputParameter, Result, Ruckig, Trajectory

from rvt_ros.core import franka


class TrajectoryError(RuntimeError):
    """Time parameterization failed; `str()` is the reason."""


@dataclass
class Limits:
    """Joint limits used for planning, as fractions of the datasheet values (Franka recommends
    staying well under them; the sim checks the velocity ones)."""

    speed_scale: float = 0.5
    accel_scale: float = 0.3
    jerk_scale: float = 0.05

    def __post_init__(self):
        for name in ("speed_scale", "accel_scale", "jerk_scale"):
            v = getattr(self, name)
            if not 0.0 < v <= 1.0:
                raise ValueError(f"{name} must be in (0, 1], got {v}")

    @property
    def velocity(self) -> np.ndarray:
        return franka.DQ_MAX * self.speed_scale

    @property
    def acceleration(self) -> np.ndarray:
        return franka.DDQ_MAX * self.accel_scale

    @property
    def jerk(self) -> np.ndarray:
        return franka.DDDQ_MAX * self.jerk_scale


@dataclass
class JointTrajectory:
    """times_s (N,) from 0, positions/velocities/accelerations (N,7) in rad, rad/s, rad/s^2."""

    times_s: np.ndarray
    positions: np.ndarray
    velocities: np.ndarray
    accelerations: np.ndarray
    kind: str = ""
    meta: dict = field(default_factory=dict)

    @property
    def duration_s(self) -> float:
        return float(self.times_s[-1]) if len(self.times_s) else 0.0

    def then(self, other: "JointTrajectory") -> "JointTrajectory":
        """This trajectory followed by `other` (which must start where this one ends, at rest)."""
        t0 = self.duration_s
        return JointTrajectory(
            np.concatenate([self.times_s, other.times_s[1:] + t0]),
            np.vstack([self.positions, other.positions[1:]]),
            np.vstack([self.velocities, other.velocities[1:]]),
            np.vstack([self.accelerations, other.accelerations[1:]]),
            kind=f"{self.kind}+{other.kind}" if self.kind else other.kind,
        )


def _sample_times(duration_s: float, dt_s: float) -> np.ndarray:
    n = max(1, int(np.ceil(duration_s / dt_s - 1e-9)))
    return np.linspace(0.0, duration_s, n + 1)


def time_parameterize(waypoints: np.ndarray, limits: Limits | None = None, dt_s: float = 0.02) -> JointTrajectory:
    """Dense joint path (M,7) rad, starting and ending at rest -> time-optimal JointTrajectory.

    The path parameter is the cumulative joint-space arc length, so a cubic spline through dense
    waypoints stays on the path between them. Raises TrajectoryError if toppra finds no profile.
    """
    limits = limits or Limits()
    wp = np.asarray(waypoints, dtype=float)
    if wp.ndim != 2 or wp.shape[1] != 7 or len(wp) < 2:
        raise TrajectoryError(f"need (M>=2, 7) waypoints, got {wp.shape}")
    seg = np.linalg.norm(np.diff(wp, axis=0), axis=1)
    keep = np.concatenate([[True], seg > 1e-9])
    wp = wp[keep]
    if len(wp) < 2:  # already there
        z = np.zeros((1, 7))
        return JointTrajectory(np.zeros(1), wp[:1].copy(), z, z.copy(), kind="line")
    s = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(wp, axis=0), axis=1))])
    path = ta.SplineInterpolator(s, wp, bc_type="clamped")
    v, a = limits.velocity, limits.acceleration
    cons = [
        constraint.JointVelocityConstraint(np.stack([-v, v], axis=1)),
        constraint.JointAccelerationConstraint(np.stack([-a, a], axis=1)),
    ]
    # toppra's own grid selection; on rare paths a grid yields a wildly slow profile, so the
    # duration is checked against the velocity bound and other grids are tried.
    bound_s = float(np.max(np.sum(np.abs(np.diff(wp, axis=0)), axis=0) / v))
    jt = None
    for grid in (None, 400, 150, 800):
        gridpoints = None if grid is None else np.linspace(0.0, s[-1], grid)
        instance = algo.TOPPRA(cons, path, gridpoints=gridpoints, parametrizer="ParametrizeConstAccel")
        candidate = instance.compute_trajectory(0.0, 0.0)
        if candidate is not None and candidate.duration < 4.0 * bound_s + 2.0:
            jt = candidate
            break
    if jt is None:
        raise TrajectoryError("toppra found no time parameterization of the path")
    t = _sample_times(jt.duration, dt_s)
    q, dq, ddq = jt(t), jt(t, 1), jt(t, 2)
    q[-1], dq[-1] = wp[-1], 0.0  # end exactly at the goal, at rest
    return JointTrajectory(t, q, dq, ddq, kind="line")


def _ruckig_sample(inp, dt_s: float, kind: str) -> JointTrajectory:
    otg = Ruckig(7)
    traj = Trajectory(7)
    result = otg.calculate(inp, traj)
    if result not in (Result.Working, Result.Finished):
        raise TrajectoryError(f"ruckig could not compute the move: {result}")
    t = _sample_times(traj.duration, dt_s)
    q, dq, ddq = (np.empty((len(t), 7)) for _ in range(3))
    for i, ti in enumerate(t):
        p, v, a = traj.at_time(float(ti))
        q[i], dq[i], ddq[i] = p, v, a
    return JointTrajectory(t, q, dq, ddq, kind=kind)


def _ruckig_input(q0, dq0, ddq0, limits: Limits):
    inp = InputParameter(7)
    inp.current_position = np.asarray(q0, dtype=float).tolist()
    inp.current_velocity = (np.zeros(7) if dq0 is None else np.asarray(dq0, dtype=float)).tolist()
    inp.current_acceleration = (np.zeros(7) if ddq0 is None else np.asarray(ddq0, dtype=float)).tolist()
    inp.max_velocity = limits.velocity.tolist()
    inp.max_acceleration = limits.acceleration.tolist()
    inp.max_jerk = limits.jerk.tolist()
    return inp


def joint_move(q0, q1, limits: Limits | None = None, dq0=None, ddq0=None, dt_s: float = 0.02) -> JointTrajectory:
    """Time-optimal, jerk-limited move from state (q0, dq0, ddq0) to q1 at rest (all (7,) rad...)."""
    limits = limits or Limits()
    inp = _ruckig_input(q0, dq0, ddq0, limits)
    inp.target_position = np.asarray(q1, dtype=float).tolist()
    inp.target_velocity = [0.0] * 7
    inp.target_acceleration = [0.0] * 7
    traj = _ruckig_sample(inp, dt_s, "joint")
    traj.positions[-1] = np.asarray(q1, dtype=float)
    return traj


def stopping(q, dq, ddq=None, limits: Limits | None = None, dt_s: float = 0.01) -> JointTrajectory:
    """Jerk-limited stop from a moving state: ends at rest wherever that takes it, (N,7)."""
    # Stopping uses nearly the full datasheet acceleration and a larger jerk: stop fast, but
    # smoothly. The 10 % left is headroom for the controller's blend from its set point into the
    # stop's first point (measured: up to 8 % over the profile's own peak).
    limits = limits or Limits(speed_scale=1.0, accel_scale=0.9, jerk_scale=0.2)
    inp = _ruckig_input(q, dq, ddq, limits)
    inp.control_interface = ControlInterface.Velocity
    inp.target_velocity = [0.0] * 7
    inp.target_acceleration = [0.0] * 7
    traj = _ruckig_sample(inp, dt_s, "stop")
    traj.velocities[-1] = 0.0
    return traj
