"""The sim's joint_trajectory_controller: trajectory validation and interpolation in sim time.

No ROS here: sim_node turns a trajectory_msgs/JointTrajectory into `validate(...)` arguments; the
in-process tools call the same methods. Semantics follow ros2_control's controller:
- positions only: linear interpolation; with velocities: cubic Hermite; with accelerations too:
  quintic Hermite;
- the first segment starts at the controller's current set point, at the trajectory's start;
- start time `start_s` (a header stamp) of None means "start on receipt";
- a new valid trajectory replaces the old one; a rejected one changes nothing (a robot at rest
  stays at rest, and a moving one finishes its last valid trajectory);
- after the last point the set point holds there.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from rvt_ros.core import franka


class TrajectoryError(ValueError):
    """A trajectory the controller refuses, with the reason."""


@dataclass(frozen=True)
class JointGroup:
    """The joints one controller owns, with limits: position (n,) rad or m, speed (n,) per s.

    coupled: the joints move as one (the gear-coupled fingers): a trajectory may name any
    non-empty subset, and all named values must agree within coupled_tol.
    """

    name: str
    joints: tuple[str, ...]
    lower: np.ndarray
    upper: np.ndarray
    max_velocity: np.ndarray
    coupled: bool = False
    coupled_tol: float = 1e-3
    #: A first point at time_from_start 0 must be this close to the current set point.
    jump_tol: float = 0.01


ARM = JointGroup("panda_arm_controller", franka.ARM_JOINTS, franka.Q_MIN, franka.Q_MAX, franka.DQ_MAX)
HAND = JointGroup(
    "panda_hand_controller",
    franka.FINGER_JOINTS,
    np.full(2, franka.FINGER_MIN_M),
    np.full(2, franka.FINGER_MAX_M),
    np.full(2, franka.FINGER_SPEED_MPS),
    coupled=True,
    jump_tol=0.002,
)

#: Slack on speed checks for rounding in the sender's time parameterization.
SPEED_TOLERANCE = 1.05
LIMIT_TOLERANCE = 1e-6


@dataclass
class Trajectory:
    """A validated trajectory in the group's joint order.

    times_s (K,) time_from_start, strictly increasing, >= 0; positions (K, n); velocities and
    accelerations (K, n) or None; start_s: absolute sim time of time_from_start 0, or None (on receipt).
    """

    times_s: np.ndarray
    positions: np.ndarray
    velocities: np.ndarray | None = None
    accelerations: np.ndarray | None = None
    start_s: float | None = None


class JointTrajectoryController:
    """Set point generator for one JointGroup.

    q0: the initial set point (n,). `sample(t)` -> (q (n,), dq (n,)) at sim time t seconds.
    """

    def __init__(self, group: JointGroup, q0):
        self.group = group
        n = len(group.joints)
        self._knots_t = np.zeros(1)
        self._knots_q = np.asarray(q0, dtype=float).reshape(1, n).copy()
        self._knots_dq = np.zeros((1, n))
        self._knots_ddq = np.zeros((1, n))
        self._order = 1  # 1 linear, 3 cubic, 5 quintic

    @property
    def end_s(self) -> float:
        """Sim time of the last point of the active trajectory (the set point holds after it)."""
        return float(self._knots_t[-1])

    def hold(self, q) -> None:
        """Drop any trajectory; hold q (n,) from now on."""
        self.__init__(self.group, q)

    def validate(self, joint_names, times_s, positions, velocities=None, accelerations=None, start_s=None) -> Trajectory:
        """Check a trajectory against the group; return it in group order or raise TrajectoryError.

        joint_names (n',) str; times_s (K,) s; positions (K, n'); velocities, accelerations (K, n') or None.
        Malformed: unknown/duplicate/missing joint names, no points, wrong lengths, NaN or inf,
        times not strictly increasing, positions beyond the limits, speeds beyond the limits.
        """
        g = self.group
        names = list(joint_names)
        if not names:
            raise TrajectoryError(f"{g.name}: no joint names")
        unknown = [j for j in names if j not in g.joints]
        if unknown:
            raise TrajectoryError(f"{g.name}: unknown joint names {unknown}; this controller owns {list(g.joints)}")
        if len(set(names)) != len(names):
            raise TrajectoryError(f"{g.name}: duplicate joint names {names}")
        if not g.coupled and len(names) != len(g.joints):
            missing = [j for j in g.joints if j not in names]
            raise TrajectoryError(f"{g.name}: missing joints {missing} (partial goals are not allowed)")
        times = np.asarray(times_s, dtype=float).reshape(-1)
        k = len(times)
        if k == 0:
            raise TrajectoryError(f"{g.name}: no points")

        def table(values, what) -> np.ndarray | None:
            if values is None:
                return None
            rows = [np.asarray(v, dtype=float).reshape(-1) for v in values]
            if all(len(r) == 0 for r in rows):
                return None
            if len(rows) != k or any(len(r) != len(names) for r in rows):
                raise TrajectoryError(f"{g.name}: every point needs {len(names)} {what} (or none at all)")
            arr = np.stack(rows)
            if not np.all(np.isfinite(arr)):
                raise TrajectoryError(f"{g.name}: {what} contain NaN or inf")
            return arr

        pos = table(positions, "positions")
        if pos is None:
            raise TrajectoryError(f"{g.name}: points have no positions")
        vel = table(velocities, "velocities")
        acc = table(accelerations, "accelerations")
        if acc is not None and vel is None:
            raise TrajectoryError(f"{g.name}: accelerations without velocities")
        if not np.all(np.isfinite(times)):
            raise TrajectoryError(f"{g.name}: time_from_start contains NaN or inf")
        if times[0] < 0:
            raise TrajectoryError(f"{g.name}: time_from_start of the first point is negative ({times[0]} s)")
        if k > 1 and not np.all(np.diff(times) > 0):
            i = int(np.argmin(np.diff(times) > 0))
            raise TrajectoryError(
                f"{g.name}: times not increasing: point {i + 1} at {times[i + 1]} s after point {i} at {times[i]} s"
            )
        if start_s is not None and not np.isfinite(start_s):
            raise TrajectoryError(f"{g.name}: start time is not finite")

        # Group order; the coupled fingers take the named value(s) for every joint.
        if g.coupled:
            if np.any(np.ptp(pos, axis=1) > g.coupled_tol):
                raise TrajectoryError(f"{g.name}: the coupled joints {names} must get equal positions")
            expand = lambda a: None if a is None else np.repeat(a.mean(axis=1, keepdims=True), len(g.joints), 1)  # noqa: E731
        else:
            order = [names.index(j) for j in g.joints]
            expand = lambda a: None if a is None else a[:, order]  # noqa: E731
        pos, vel, acc = expand(pos), expand(vel), expand(acc)

        lo, hi = g.lower - LIMIT_TOLERANCE, g.upper + LIMIT_TOLERANCE
        bad = np.argwhere((pos < lo) | (pos > hi))
        if len(bad):
            i, j = bad[0]
            raise TrajectoryError(
                f"{g.name}: point {i} puts {g.joints[j]} at {pos[i, j]:.4f}, beyond its limits "
                f"[{g.lower[j]:.4f}, {g.upper[j]:.4f}]"
            )
        vmax = g.max_velocity * SPEED_TOLERANCE
        if vel is not None:
            bad = np.argwhere(np.abs(vel) > vmax)
            if len(bad):
                i, j = bad[0]
                raise TrajectoryError(
                    f"{g.name}: point {i} velocity of {g.joints[j]} {vel[i, j]:.3f} exceeds {g.max_velocity[j]:.3f}"
                )
        if k > 1:
            speed = np.abs(np.diff(pos, axis=0)) / np.diff(times)[:, None]
            bad = np.argwhere(speed > vmax)
            if len(bad):
                i, j = bad[0]
                raise TrajectoryError(
                    f"{g.name}: segment {i}->{i + 1} moves {g.joints[j]} at {speed[i, j]:.3f}/s, "
                    f"beyond its speed limit {g.max_velocity[j]:.3f}/s"
                )
        return Trajectory(times, pos, vel, acc, None if start_s is None else float(start_s))

    def set_trajectory(self, traj: Trajectory, now_s: float) -> None:
        """Start a validated trajectory at sim time now_s (or at traj.start_s); raises TrajectoryError
        if its first segment, from the current set point, would be too fast."""
        start = now_s if traj.start_s is None else traj.start_s
        anchor_t = max(now_s, start)
        q_a, dq_a = self.sample(anchor_t)
        t_abs = start + traj.times_s
        keep = t_abs >= anchor_t
        if not np.any(keep):
            # Every point is in the past: go to the last one, as fast as the limits allow.
            keep[-1] = True
            t_abs = t_abs.copy()
            gap = np.abs(traj.positions[-1] - q_a) / self.group.max_velocity
            t_abs[-1] = anchor_t + max(float(np.max(gap)), 1e-3)
        first = int(np.argmax(keep))
        dt = t_abs[first] - anchor_t
        step = np.abs(traj.positions[first] - q_a)
        at_anchor = dt <= 1e-9  # a point at the anchor instant replaces the current set point
        if at_anchor:
            if np.any(step > self.group.jump_tol):
                j = int(np.argmax(step))
                raise TrajectoryError(
                    f"{self.group.name}: the first point, due now, is {step[j]:.4f} from the current "
                    f"set point of {self.group.joints[j]}: give it time"
                )
        elif np.any(step / dt > self.group.max_velocity * SPEED_TOLERANCE):
            j = int(np.argmax(step / dt / self.group.max_velocity))
            raise TrajectoryError(
                f"{self.group.name}: reaching the first point moves {self.group.joints[j]} at "
                f"{step[j] / dt:.3f}/s, beyond its speed limit {self.group.max_velocity[j]:.3f}/s"
            )
        sel = slice(first, None)
        n = len(self.group.joints)
        m = len(t_abs[sel])
        vel = traj.velocities[sel] if traj.velocities is not None else np.zeros((m, n))
        acc = traj.accelerations[sel] if traj.accelerations is not None else np.zeros((m, n))
        if at_anchor:
            self._knots_t, self._knots_q, self._knots_dq, self._knots_ddq = t_abs[sel], traj.positions[sel], vel, acc
        else:
            self._knots_t = np.concatenate([[anchor_t], t_abs[sel]])
            self._knots_q = np.vstack([q_a, traj.positions[sel]])
            self._knots_dq = np.vstack([dq_a, vel])
            self._knots_ddq = np.vstack([np.zeros(n), acc])
        if traj.velocities is None:
            self._order = 1
            self._knots_dq = np.zeros_like(self._knots_q)
        else:
            self._order = 5 if traj.accelerations is not None else 3

    def submit(self, joint_names, times_s, positions, velocities=None, accelerations=None, start_s=None, now_s=0.0):
        """validate() + set_trajectory(); raises TrajectoryError and changes nothing when rejected."""
        self.set_trajectory(self.validate(joint_names, times_s, positions, velocities, accelerations, start_s), now_s)

    def sample(self, t: float) -> tuple[np.ndarray, np.ndarray]:
        """Set point at sim time t: position (n,) and velocity (n,)."""
        kt = self._knots_t
        if t <= kt[0]:
            return self._knots_q[0].copy(), (self._knots_dq[0].copy() if t == kt[0] else np.zeros_like(self._knots_q[0]))
        if t >= kt[-1]:
            return self._knots_q[-1].copy(), np.zeros_like(self._knots_q[-1])
        i = int(np.searchsorted(kt, t, side="right")) - 1
        h = kt[i + 1] - kt[i]
        s = (t - kt[i]) / h
        q0, q1 = self._knots_q[i], self._knots_q[i + 1]
        if self._order == 1:
            return q0 + s * (q1 - q0), (q1 - q0) / h
        v0, v1 = self._knots_dq[i] * h, self._knots_dq[i + 1] * h
        if self._order == 3:
            h00, h10, h01, h11 = 2 * s**3 - 3 * s**2 + 1, s**3 - 2 * s**2 + s, -2 * s**3 + 3 * s**2, s**3 - s**2
            d00, d10, d01, d11 = 6 * s**2 - 6 * s, 3 * s**2 - 4 * s + 1, -6 * s**2 + 6 * s, 3 * s**2 - 2 * s
            return h00 * q0 + h10 * v0 + h01 * q1 + h11 * v1, (d00 * q0 + d10 * v0 + d01 * q1 + d11 * v1) / h
        a0, a1 = self._knots_ddq[i] * h * h, self._knots_ddq[i + 1] * h * h
        # Quintic Hermite basis on [0, 1] (rows: value, derivative) against (q0, v0, a0, a1, v1, q1);
        # one matrix product, as this runs at every physics step.
        s2, s3, s4, s5 = s * s, s**3, s**4, s**5
        basis = np.array([
            [1 - 10 * s3 + 15 * s4 - 6 * s5, s - 6 * s3 + 8 * s4 - 3 * s5, 0.5 * s2 - 1.5 * s3 + 1.5 * s4 - 0.5 * s5,
             0.5 * s3 - s4 + 0.5 * s5, -4 * s3 + 7 * s4 - 3 * s5, 10 * s3 - 15 * s4 + 6 * s5],
            [-30 * s2 + 60 * s3 - 30 * s4, 1 - 18 * s2 + 32 * s3 - 15 * s4, s - 4.5 * s2 + 6 * s3 - 2.5 * s4,
             1.5 * s2 - 4 * s3 + 2.5 * s4, -12 * s2 + 28 * s3 - 15 * s4, 30 * s2 - 60 * s3 + 30 * s4],
        ])
        value, slope = basis @ np.stack((q0, v0, a0, a1, v1, q1))
        return value, slope / h
