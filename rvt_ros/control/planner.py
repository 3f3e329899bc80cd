"""Motion to a keyframe pose, RLBench style: a straight tool line first, a joint-space move if the
line fails; with collision checking, approach along the tool axis and detours via a safe height.

    planner = MotionPlanner(ik)
    plan = planner.plan(q_now, position, quaternion_xyzw, ignore_collisions=False,
                        cloud=points, finger_m=0.04)   # -> Plan, or raises PlanError(reason)

The collision model: the arm's capsules (collision.py) against the sensed cloud, after removing
(1) the robot's own points at the current joints (capsules + a margin), (2) points held between
closed fingers (attached to the hand), and (3) the final approach corridor at the target (the
object being grasped or touched is meant to be there).
"""
from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np
from scipy.spatial import cKDTree
from scipy.spatial.transform import Rotation

from rvt_ros.control import collision
from rvt_ros.control.ik import IKError, PandaIK
from rvt_ros.control.path import PathError, cartesian_line, tool_positions
from rvt_ros.control.trajectory import JointTrajectory, Limits, TrajectoryError, joint_move, time_parameterize
from rvt_ros.core import franka


class PlanError(RuntimeError):
    """No acceptable motion; `reason` says why."""

    def __init__(self, reason: str):
        super().__init__(reason)
        self.reason = reason


@dataclass
class PlannerConfig:
    """approach_m: length of the approach/retreat along the tool axis (m). corridor_radius_m:
    radius of the exempt approach corridor around the target's tool axis. collision_margin_m:
    clearance the capsules must keep from obstacle points. self_filter_margin_m: points this close
    to the arm at the start are the arm's own. safe_height_m: detour height (m above the table);
    the detour also clears the highest obstacle point by detour_clearance_m. voxel_m: cloud
    down-sampling. check_every_s: collision check period along a trajectory (s)."""

    approach_m: float = 0.08
    corridor_radius_m: float = 0.10
    collision_margin_m: float = 0.01
    self_filter_margin_m: float = 0.03
    safe_height_m: float = 0.35
    detour_clearance_m: float = 0.15
    voxel_m: float = 0.01
    check_every_s: float = 0.04
    limits: Limits = field(default_factory=Limits)
    dt_s: float = 0.02


@dataclass
class Plan:
    """trajectory: the whole motion (starts at q_start, ends at rest at q_goal). kind: its
    segments, e.g. "line" or "line+joint+line". tool_path (N,3) m for display. planning_s: time."""

    trajectory: JointTrajectory
    q_goal: np.ndarray
    kind: str
    tool_path: np.ndarray
    planning_s: float = 0.0
    obstacle_points: int = 0


def _tool_z(quat) -> np.ndarray:
    return Rotation.from_quat(quat).as_matrix()[:, 2]


class MotionPlanner:
    """Plans collision-checked (or straight) motions of the Panda; see the module docstring."""

    # Links whose capsules are checked against the cloud: the base and shoulder cannot move into it.
    _MOVING = np.array([i for i, n in enumerate(collision.LINKS) if n not in ("panda_link0", "panda_link1")])

    def __init__(self, ik: PandaIK | None = None, config: PlannerConfig | None = None):
        self.ik = ik or PandaIK()
        self.config = config or PlannerConfig()

    # ---- building blocks ------------------------------------------------------------------------
    def move(self, q0: np.ndarray, position, quat, q_goal: np.ndarray | None = None) -> JointTrajectory:
        """Straight tool line to the pose if possible, else a Ruckig joint move to q_goal (or IK)."""
        cfg = self.config
        try:
            wp = cartesian_line(self.ik, q0, position, quat)
            return time_parameterize(wp, cfg.limits, cfg.dt_s)
        except (PathError, TrajectoryError):
            pass
        if q_goal is None:
            q_goal = self.ik.solve(position, quat, q0)
        return joint_move(q0, q_goal, cfg.limits, dt_s=cfg.dt_s)

    def move_to(self, q0: np.ndarray, position, quat, q_goal: np.ndarray) -> JointTrajectory:
        """Like move(), but ending exactly at q_goal (a config of that pose): a line that ends in
        another config of the same pose is followed by a short joint move (self-motion)."""
        cfg = self.config
        traj = self.move(q0, position, quat, q_goal)
        gap = float(np.max(np.abs(traj.positions[-1] - q_goal)))
        if gap > 0.2:  # a long self-motion would swing the tool: one joint move instead
            return joint_move(q0, q_goal, cfg.limits, dt_s=cfg.dt_s)
        if gap > 1e-4:
            traj = traj.then(joint_move(traj.positions[-1], q_goal, cfg.limits, dt_s=cfg.dt_s))
        return traj

    def line(self, q0: np.ndarray, position, quat) -> JointTrajectory:
        """Straight tool line only (approach, retreat); raises PathError."""
        wp = cartesian_line(self.ik, q0, position, quat)
        return time_parameterize(wp, self.config.limits, self.config.dt_s)

    def obstacles(self, cloud, q0: np.ndarray, finger_m: float, position, quat, cloud_q=None) -> collision.ObstacleCloud:
        """The sensed cloud minus the robot's own points, attached points and the approach corridor.

        cloud_q (7,): the joints when the cloud was sensed, if the arm may have moved since: the
        arm's points there are removed too (no phantom obstacle where the arm was)."""
        cfg = self.config
        obs = collision.ObstacleCloud(np.zeros((0, 3)) if cloud is None else cloud, cfg.voxel_m)
        if len(obs) == 0:
            return obs
        P = obs.points
        A, B, R = self.ik.capsules(q0, finger_m)
        drop = collision.points_near_robot(P, A, B, R, cfg.self_filter_margin_m)
        if cloud_q is not None and np.max(np.abs(np.asarray(cloud_q) - q0)) > 1e-3:
            drop |= collision.points_near_robot(P, *self.ik.capsules(cloud_q, finger_m), cfg.self_filter_margin_m)
        # Held between the fingers (closed at all): attached to the hand, moves with it, and is
        # checked against the rest along the path (its support, e.g. the table under it, is not).
        self._attached_local = np.zeros((0, 3))
        if finger_m < franka.FINGER_MAX_M - 0.002:
            T = self.ik.tool_pose(q0)
            local = (P - T[:3, 3]) @ T[:3, :3]
            held = (np.abs(local[:, 0]) < 0.04) & (np.abs(local[:, 1]) < finger_m + 0.01) & (np.abs(local[:, 2]) < 0.05)
            self._attached_local = local[held]
            if held.any():
                d, _ = cKDTree(P[held]).query(P, k=1)
                drop |= d < cfg.self_filter_margin_m
        # The final approach corridor: a cylinder along the target's tool axis, from the
        # pre-approach pose to just past the target.
        z = _tool_z(quat)
        rel = P - np.asarray(position, dtype=float)
        axial = rel @ z
        radial = np.linalg.norm(rel - axial[:, None] * z, axis=1)
        drop |= (axial > -cfg.approach_m - 0.12) & (axial < 0.04) & (radial < cfg.corridor_radius_m)
        return obs.without(drop)

    def clearance_m(self, traj: JointTrajectory, obs: collision.ObstacleCloud, finger_m: float, up_to_m: float = np.inf) -> float:
        """Smallest clearance (m) between the moving links (and any attached points) and the
        obstacles, at every check_every_s along traj; above up_to_m it only means "more than
        up_to_m" (collision.ObstacleCloud.clearance_m)."""
        if len(obs) == 0:
            return float("inf")
        step = max(1, int(round(self.config.check_every_s / max(self.config.dt_s, 1e-6))))
        qs = traj.positions[list(range(0, len(traj.positions), step)) + [len(traj.positions) - 1]]
        capsules = [self.ik.capsules(q, finger_m) for q in qs]
        A, B = np.stack([c[0] for c in capsules]), np.stack([c[1] for c in capsules])  # (M,K,3)
        best = obs.clearance_m(A, B, capsules[0][2], self._MOVING, up_to_m)
        attached = getattr(self, "_attached_local", np.zeros((0, 3)))
        if len(attached):
            T = np.stack([self.ik.tool_pose(q) for q in qs])  # (M,4,4)
            moved = np.einsum("mij,pj->mpi", T[:, :3, :3], attached) + T[:, None, :3, 3]  # (M,P,3)
            best = min(best, obs.nearest_m(moved.reshape(-1, 3), up_to_m))
        return best

    # ---- the planner ----------------------------------------------------------------------------
    def plan(self, q0, position, quat, ignore_collisions: bool = True, cloud=None, finger_m: float = franka.FINGER_MAX_M, cloud_q=None) -> Plan:
        """Joints now (7,) rad, target tool pose ((3,) m, (4,) xyzw) -> Plan. Raises PlanError.

        cloud (N,3) m: sensed points (used when ignore_collisions is False); cloud_q: the joints
        when it was sensed (see obstacles)."""
        t_start = time.perf_counter()
        q0 = np.asarray(q0, dtype=float)
        position = np.asarray(position, dtype=float)
        quat = np.asarray(quat, dtype=float) / np.linalg.norm(quat)
        try:
            q_goal = self.ik.solve(position, quat, q0)
        except IKError as e:
            raise PlanError(f"unreachable: {e.reason}") from None
        if ignore_collisions:
            traj = self._or_fail(lambda: self.move(q0, position, quat, q_goal), "straight move")
            return self._finish(traj, traj.kind, t_start, 0)

        self._attached_local = np.zeros((0, 3))
        obs = self.obstacles(cloud, q0, finger_m, position, quat, cloud_q)
        candidates = self._candidates(q0, position, quat, q_goal, obs)
        reasons = []
        for name, build in candidates:
            try:
                traj = build()
            except (IKError, PathError, TrajectoryError, PlanError) as e:
                reasons.append(f"{name}: {getattr(e, 'reason', str(e))}")
                continue
            c = self.clearance_m(traj, obs, finger_m, up_to_m=self.config.collision_margin_m)
            if c >= self.config.collision_margin_m:
                return self._finish(traj, traj.kind, t_start, len(obs))
            reasons.append(f"{name}: blocked (clearance {c * 1000:.0f} mm)")
        raise PlanError("no collision-free path: " + "; ".join(reasons))

    def _candidates(self, q0, position, quat, q_goal, obs):
        """(name, builder) in order of preference: direct approach; back out along the tool axis,
        then direct; back out, up to a safe height, over, down and in along the tool axis."""
        cfg = self.config
        z = _tool_z(quat)
        pre = position - cfg.approach_m * z
        top = max(cfg.safe_height_m, float(obs.points[:, 2].max()) + cfg.detour_clearance_m if len(obs) else 0.0)
        p_now, q_now_quat = self.ik.forward(q0)

        def backwards(q_from, to_position) -> tuple[np.ndarray, JointTrajectory]:
            # Lines into the goal are solved backwards from the goal's joints, so that the motion
            # ends exactly at q_goal; the returned config is where the line must start.
            wp = cartesian_line(self.ik, q_from, to_position, quat)[::-1]
            return wp[0], time_parameterize(wp, cfg.limits, cfg.dt_s)

        def retreat() -> JointTrajectory | None:
            # back out along the current tool axis (out of a grasp, a drawer, a peg)
            back = p_now - cfg.approach_m * _tool_z(q_now_quat)
            return self.line(q0, back, q_now_quat)

        def direct(q_start=None, t_first=None) -> JointTrajectory:
            q_start = q0 if q_start is None else q_start
            q_pre, t_in = backwards(q_goal, pre)
            t = self.move_to(q_start, pre, quat, q_pre).then(t_in)
            return t if t_first is None else t_first.then(t)

        def retreat_direct() -> JointTrajectory:
            t_back = retreat()
            return direct(t_back.positions[-1], t_back)

        def detour() -> JointTrajectory:
            try:
                t_back = retreat()
            except (PathError, TrajectoryError):
                t_back = None
            q_s = q0 if t_back is None else t_back.positions[-1]
            p_s, quat_s = self.ik.forward(q_s)
            up = np.array([p_s[0], p_s[1], max(top, p_s[2])])
            t_up = self.line(q_s, up, quat_s) if up[2] > p_s[2] + 1e-3 else None
            if t_back is not None:
                t_up = t_back if t_up is None else t_back.then(t_up)
            q_up = q0 if t_up is None else t_up.positions[-1]
            over = np.array([pre[0], pre[1], max(top, pre[2])])
            q_pre, t_in = backwards(q_goal, pre)
            if over[2] > pre[2] + 1e-3:
                q_over, t_down = backwards(q_pre, over)
                t_in = t_down.then(t_in)
            else:
                q_over = q_pre
            t_over = self.move_to(q_up, over, quat, q_over)
            t = t_over if t_up is None else t_up.then(t_over)
            return t.then(t_in)

        return [("direct", direct), ("retreat, direct", retreat_direct), ("detour", detour)]

    def _or_fail(self, build, what):
        try:
            return build()
        except (IKError, PathError, TrajectoryError) as e:
            raise PlanError(f"{what}: {getattr(e, 'reason', str(e))}") from None

    def _finish(self, traj: JointTrajectory, kind: str, t_start: float, n_obs: int) -> Plan:
        step = max(1, len(traj.positions) // 100)
        path = tool_positions(self.ik, np.vstack([traj.positions[::step], traj.positions[-1:]]))
        return Plan(traj, traj.positions[-1].copy(), kind, path, time.perf_counter() - t_start, n_obs)
