"""The keyframe executor as a ROS-free state machine; executor_node only adapts it to topics.

    ex = Executor(ExecutorConfig())
    ex.joint_state(names, positions, velocities, stamp_s)   # partial messages are merged by name
    ex.points(xyz)                                          # (N,3) m, the latest sensed cloud
    outs = ex.action(json_text, now_s)                      # -> [Status, PathMarker, ArmGoal, ...]
    outs = ex.tick(now_s)                                   # done detection, gripper phase
    outs = ex.stop(now_s)                                   # jerk-limited stop, then hold

An action is: validate (schema, safety) -> plan (planner.py) -> the arm trajectory -> wait until
the trajectory time has elapsed and the joints have been still for a short hold -> the gripper goal
-> wait until the fingers stop -> succeeded, with the remaining pose error and settled_stamp.
A valid action that arrives while another runs replaces it, as joint_trajectory_controller does
with a new goal: the running one ends "stopped" (reason "preempted by action ..."), the arm brakes,
jerk-limited, from where it is commanded to be when the new goal starts, and the new plan starts
where the brake ends, in one trajectory. An action refused (malformed, unsafe, unplannable)
leaves the running one alone.
Times (now_s, stamps) are the node's clock: sim time under use_sim_time.
"""
from __future__ import annotations

import json
import time
from collections import deque
from dataclasses import dataclass, field

import numpy as np

from rvt_ros.control import gripper, safety
from rvt_ros.control.ik import PandaIK
from rvt_ros.control.planner import MotionPlanner, Plan, PlanError, PlannerConfig
from rvt_ros.control.trajectory import JointTrajectory, TrajectoryError, joint_move, stopping
from rvt_ros.core import franka, schemas


@dataclass
class ArmGoal:
    """A trajectory for the arm controller; times_s (N,) from the start (stamp 0 = on receipt)."""

    times_s: np.ndarray
    positions: np.ndarray
    velocities: np.ndarray
    accelerations: np.ndarray
    joint_names: tuple = franka.ARM_JOINTS


@dataclass
class HandGoal:
    times_s: np.ndarray
    positions: np.ndarray
    joint_names: tuple = franka.FINGER_JOINTS


@dataclass
class PathMarker:
    """The planned tool path (N,3) m in panda_link0."""

    points: np.ndarray


@dataclass
class Status:
    """A dict valid against msg_schemas/executor_status.schema.json."""

    message: dict


@dataclass
class ExecutorConfig:
    """still_rad_s / hold_s: joints slower than this for hold_s count as settled. settle_timeout_s:
    beyond the trajectory's end, stop waiting (sim time). An arm whose joints then stayed within
    stall_rad over the last stall_window_s is pressed against something (a peg jammed in a hole
    chatters in place) and counts as settled there, with the remaining error in the status; an arm
    still on its way fails the action. gripper_timeout_s likewise for the hand.
    dry_run: plan and publish the path, move nothing. stale_joint_states_s: refuse to plan from
    joint states older than this (a dead driver). moved_rad: a joint change that proves the
    controller took the trajectory. reached_m / reached_deg: the remaining error that counts as
    "reached" in the status (contact moves may succeed without reaching)."""

    safety: safety.SafetyConfig = field(default_factory=safety.SafetyConfig)
    planner: PlannerConfig = field(default_factory=PlannerConfig)
    gripper: gripper.GripperConfig = field(default_factory=gripper.GripperConfig)
    still_rad_s: float = 0.02
    hold_s: float = 0.15
    settle_timeout_s: float = 5.0
    stall_window_s: float = 0.5
    stall_rad: float = 0.01
    gripper_timeout_s: float = 3.0
    dry_run: bool = False
    stale_joint_states_s: float = 1.0
    moved_rad: float = 2e-3
    reached_m: float = 0.005
    reached_deg: float = 3.0


@dataclass
class _Active:
    id: str
    position: np.ndarray
    quaternion: np.ndarray
    gripper_open: bool
    plan: Plan | None = None
    received_wall: float = 0.0
    start_s: float = 0.0
    phase: str = "arm"  # arm | gripper
    still_since: float | None = None
    after_end: deque = field(default_factory=deque)  # (time s, joints (7,) rad) over the last stall_window_s
    hand_start_s: float = 0.0
    hand_end_s: float = 0.0
    q_start: np.ndarray | None = None
    sent: ArmGoal | None = None  # the arm trajectory sent for it (times from sent_s), a brake included
    sent_s: float = 0.0
    replaced: "_Active | None" = None  # the action it replaced: its motion runs on until the brake's start
    moved: bool = False
    timings: dict = field(default_factory=dict)


#: How far ahead (s) a replacing trajectory starts, covering its planning and its transport: the
#: brake begins from the running trajectory's commanded state at that time, never behind it.
PREEMPT_LOOKAHEAD_S = 0.25


def _since(since_s: float | None, now_s: float, holds: bool) -> float | None:
    """When a condition began to hold (s), given when it began so far; None while it does not."""
    if not holds:
        return None
    return now_s if since_s is None else since_s


class Executor:
    """See the module docstring. Not thread-safe: the node serializes calls with a lock."""

    def __init__(self, config: ExecutorConfig | None = None, ik: PandaIK | None = None, clock=None):
        """clock: () -> the node's time now (s), where time runs on while an action is planned
        (executor_node); None in process, where the simulator waits for the planner."""
        self.config = config or ExecutorConfig()
        self.clock = clock
        self.ik = ik or PandaIK()
        self.planner = MotionPlanner(self.ik, self.config.planner)
        self._pos: dict[str, float] = {}
        self._vel: dict[str, float] = {}
        self._cloud: np.ndarray | None = None
        self._js_time: float | None = None
        self._cloud_q: np.ndarray | None = None
        #: The last commanded arm set point (end of the last goal) and finger target: where the
        #: controllers are, which can differ from the measured state after contact.
        self._arm_target: np.ndarray | None = None
        self._hand_target_m: float | None = None
        self.state = "idle"
        self.active: _Active | None = None
        self.last_gripper_open: bool | None = None
        self.last_grasped: bool | None = None
        self._last_id = ""

    def warm_up(self) -> None:
        """Plan one short line and one joint move (imports toppra, fills caches): the first real
        action is then as fast as the rest."""
        p, quat = self.ik.forward(franka.Q_READY)
        self.planner.plan(franka.Q_READY, p + np.array([0.02, 0.0, -0.02]), quat)
        joint_move(franka.Q_READY, franka.Q_READY + 0.01)

    # ---- inputs -------------------------------------------------------------------------------
    def joint_state(self, names, positions, velocities=None, stamp_s: float | None = None) -> None:
        """Merge a (possibly partial) joint state by name: names (n,), positions (n,), velocities (n,) or empty."""
        vel = list(velocities) if velocities is not None and len(velocities) == len(names) else None
        if stamp_s is not None:
            self._js_time = float(stamp_s)
        before = self.q() if self.has_state else None
        for i, name in enumerate(names):
            self._pos[name] = float(positions[i])
            self._vel[name] = float(vel[i]) if vel is not None else 0.0
        if before is not None and np.max(np.abs(self.q() - before)) > 0.1:
            # a jump no controller makes: the robot was reset or re-homed, set points with it
            self._arm_target = None
            self._hand_target_m = None

    def points(self, xyz: np.ndarray | None) -> None:
        """xyz (N,3) m in panda_link0, the latest sensed cloud; the joints now are kept with it."""
        self._cloud = None if xyz is None else np.asarray(xyz, dtype=float).reshape(-1, 3)
        self._cloud_q = self.q() if self.has_state else None

    @property
    def has_state(self) -> bool:
        return all(j in self._pos for j in franka.ARM_JOINTS)

    def q(self) -> np.ndarray:
        return np.array([self._pos[j] for j in franka.ARM_JOINTS])

    def dq(self) -> np.ndarray:
        return np.array([self._vel.get(j, 0.0) for j in franka.ARM_JOINTS])

    def fingers(self) -> tuple[np.ndarray, np.ndarray]:
        """Finger positions (2,) m and speeds (2,) m/s; a hand that reports nothing reads as open."""
        p = np.array([self._pos.get(j, franka.FINGER_MAX_M) for j in franka.FINGER_JOINTS])
        v = np.array([self._vel.get(j, 0.0) for j in franka.FINGER_JOINTS])
        return p, v

    # ---- status -------------------------------------------------------------------------------
    def _status(self, state: str, now_s: float, reason: str = "", action_id: str | None = None, **extra) -> Status:
        self.state = state
        if action_id is not None:
            self._last_id = action_id
        msg = {
            "id": self._last_id,
            "state": state,
            "reason": reason,
            "stamp": float(now_s),
            "gripper_open": self.last_gripper_open,
            "grasped": self.last_grasped,
            "dry_run": bool(self.config.dry_run),
        }
        a = self.active
        if a is not None:
            msg["timings"] = {k: float(v) for k, v in a.timings.items()}
            if a.plan is not None:
                msg["plan"] = a.plan.kind
                msg["obstacle_points"] = int(a.plan.obstacle_points)
        msg.update(extra)
        return Status(schemas.validate("executor_status", msg))

    def idle_status(self, now_s: float, reason: str = "waiting for joint states") -> Status:
        return self._status("idle", now_s, reason)

    def _refuse(self, now_s: float, reason: str, action_id: str) -> list:
        """A new action failed before it replaced anything: the running one (if any) goes on."""
        running = self.active
        out = [self._status("failed", now_s, reason, action_id=action_id, remaining_error=None, settled_stamp=None)]
        if running is not None:  # the node's state is the running action's again
            out.append(self._status(self.state_of_active(), now_s, "", action_id=running.id))
        return out

    def _remaining_error(self) -> dict | None:
        a = self.active
        if a is None or not self.has_state:
            return None
        dp, dr = self.ik.pose_error(self.q(), a.position, a.quaternion)
        return {"position_m": dp, "rotation_deg": dr}

    # ---- actions ------------------------------------------------------------------------------
    def action(self, text: str, now_s: float, on_planning=None) -> list:
        """A /rvt/action JSON text -> outputs. Anything invalid -> a failed status and no motion.

        on_planning(outputs): called with the "planning" status before planning starts, so a node
        can publish it at once (it is then not repeated in the returned list).
        """
        wall0 = time.perf_counter()
        try:
            msg = schemas.parse("keyframe_action", text)
        except schemas.SchemaError as e:
            aid = ""
            try:  # echo the id if the text has one, so the sender can match the failure

                aid = str(json.loads(text).get("id", ""))
            except Exception:  # noqa: BLE001 - any garbage is just "no id"
                pass
            return self._refuse(now_s, f"malformed action: {e}", aid)
        aid = msg["id"]
        if not self.has_state:
            return self._refuse(now_s, "no /joint_states received yet", aid)
        if self._js_time is not None and now_s - self._js_time > self.config.stale_joint_states_s:
            return self._refuse(now_s, f"joint states are stale: the last came {now_s - self._js_time:.2f} s ago", aid)
        replaced = self.active
        lookahead = PREEMPT_LOOKAHEAD_S
        brake = self._brake(replaced, now_s + lookahead) if replaced is not None else None
        q0 = brake.positions[-1] if brake is not None else self.q()
        p_now, quat_now = self.ik.forward(q0)
        try:
            quat = safety.check_target(msg["position"], msg["quaternion"], p_now, quat_now, self.config.safety)
        except safety.SafetyError as e:
            return self._refuse(now_s, e.reason, aid)
        if replaced is None:
            out = [self._status("planning", now_s, action_id=aid)]
            if on_planning is not None:
                on_planning(out)
                out = []
        else:
            out = []
        finger_now = float(np.mean(self.fingers()[0]))

        def plan_from(q_start):
            plan = self.planner.plan(q_start, np.asarray(msg["position"], dtype=float), quat, ignore_collisions=bool(msg["ignore_collisions"]),
                                     cloud=self._cloud, finger_m=finger_now, cloud_q=self._cloud_q)
            safety.check_trajectory(plan.trajectory.positions, plan.trajectory.velocities)
            return plan
        try:
            plan = plan_from(q0)
            late = self._since(now_s) + 0.03 - lookahead
            if brake is not None and late > 0:  # planning outran the lookahead: brake later, plan again
                lookahead += 2 * late + 0.05
                brake = self._brake(replaced, now_s + lookahead)
                q0 = brake.positions[-1]
                plan = plan_from(q0)
        except (PlanError, safety.SafetyError) as e:
            return out + self._refuse(now_s, e.reason, aid)
        if replaced is not None:
            out += self._end_replaced(replaced, now_s, aid)
        self.active = a = _Active(aid, np.asarray(msg["position"], dtype=float), quat, bool(msg["gripper_open"]), received_wall=wall0,
                                  replaced=replaced if brake is not None else None)
        if replaced is not None:
            out.append(self._status("planning", now_s, action_id=aid))
        a.plan = plan
        a.timings["planning_s"] = plan.planning_s
        out.append(PathMarker(plan.tool_path))
        if self.config.dry_run:
            a.timings["latency_s"] = time.perf_counter() - wall0
            out.append(self._status("succeeded", now_s, "dry run: planned, not executed", remaining_error=self._remaining_error(), settled_stamp=float(now_s)))
            self.active = None
            return out
        tr = plan.trajectory
        # the goal goes out after planning, and the controller starts it on receipt
        elapsed = self._since(now_s)
        a.start_s = float(now_s) + elapsed
        a.q_start = q0
        if brake is not None:
            # one trajectory: the brake from the running motion's state at the lookahead, then the plan
            # Its first point, the brake's start, lies at now_s + lookahead; the controller blends
            # into it from where the running motion is at receipt.
            offset = max(0.0, lookahead - elapsed)
            end = offset + float(brake.times_s[-1])
            times = np.concatenate([brake.times_s + offset, tr.times_s[1:] + end])
            positions = np.clip(np.concatenate([brake.positions, tr.positions[1:]]), franka.Q_MIN, franka.Q_MAX)
            a.sent = ArmGoal(times, positions, np.concatenate([brake.velocities, tr.velocities[1:]]),
                             np.concatenate([brake.accelerations, tr.accelerations[1:]]))
            a.sent_s = float(now_s) + elapsed
            out.append(a.sent)
            a.start_s = a.sent_s + end
            a.timings["lead_in_s"] = end
            self._arm_target = tr.positions[-1].copy()
        elif len(tr.times_s) > 1:
            # The first sample is the current state: the controller starts from its own set point.
            # If contact held the arm away from that set point, give the first segment time.
            lead = 0.0
            if self._arm_target is not None:
                gap = np.abs(tr.positions[1] - self._arm_target)
                lead = max(0.0, float(np.max(gap / (0.5 * franka.DQ_MAX))) - float(tr.times_s[1]))
            a.start_s += lead
            a.timings["lead_in_s"] = lead
            a.sent = ArmGoal(tr.times_s[1:] + lead, tr.positions[1:], tr.velocities[1:], tr.accelerations[1:])
            a.sent_s = float(now_s) + elapsed
            out.append(a.sent)
            self._arm_target = tr.positions[-1].copy()
        a.timings["latency_s"] = time.perf_counter() - wall0
        out.append(self._status("executing", now_s))
        return out

    def _since(self, now_s: float) -> float:
        """The node's time since now_s (s): the planning just done, under ROS; 0 in process."""
        return max(0.0, self.clock() - now_s) if self.clock is not None else 0.0

    def state_of_active(self) -> str:
        return "executing" if self.active is not None and self.active.plan is not None else "planning"

    # ---- progress -----------------------------------------------------------------------------
    def tick(self, now_s: float) -> list:
        """Advance done detection; returns outputs (hand goal, final status) when something changes."""
        a = self.active
        if a is None or a.plan is None:
            return []
        cfg = self.config
        if a.phase == "arm":
            if not a.moved and a.q_start is not None and np.max(np.abs(self.q() - a.q_start)) > cfg.moved_rad:
                a.moved = True
            end = a.start_s + a.plan.trajectory.duration_s
            if now_s < end:
                return []
            speed = float(np.max(np.abs(self.dq())))
            a.still_since = _since(a.still_since, now_s, speed < cfg.still_rad_s)
            a.after_end.append((now_s, self.q()))
            while a.after_end[0][0] < now_s - cfg.stall_window_s:
                a.after_end.popleft()
            settled = a.still_since is not None and now_s - a.still_since >= cfg.hold_s
            if not settled and now_s - end < cfg.settle_timeout_s:
                return []
            if not settled and not self._stalled(a):
                err = self._remaining_error()
                return self._fail_keep(now_s, f"arm did not settle within {cfg.settle_timeout_s} s of the trajectory end", err)
            planned = float(np.max(np.abs(a.plan.q_goal - a.q_start))) if a.q_start is not None else 0.0
            if not a.moved and planned > 5 * cfg.moved_rad:
                # Both are seen: a rejected goal, and a closed gripper on a jointed prop (a tap's
                # lever) that stops a small move into its constraint.
                return self._fail_keep(now_s, f"the arm did not move ({planned:.3f} rad planned): the controller rejected or "
                                       "ignored the trajectory, or a contact held the arm", self._remaining_error())
            a.timings["execution_s"] = now_s - a.start_s
            finger_p, _ = self.fingers()
            times, pos = gripper.command(a.gripper_open, float(np.mean(finger_p)), cfg.gripper, self._hand_target_m)
            self._hand_target_m = float(pos[-1, 0])
            a.phase = "gripper"
            a.hand_start_s = now_s
            a.hand_end_s = now_s + float(times[-1])
            a.still_since = None
            self.last_gripper_open = a.gripper_open
            return [HandGoal(times, pos)]
        # gripper phase: the travel time has passed and the fingers have stopped (or timed out)
        if now_s < a.hand_end_s and not (not a.gripper_open and now_s - a.hand_start_s > 0.2 and self._fingers_still()):
            return []
        if self._fingers_still():
            if a.still_since is None:
                a.still_since = now_s
        else:
            a.still_since = None
        settled = a.still_since is not None and now_s - a.still_since >= cfg.hold_s
        if not settled and now_s - a.hand_end_s < cfg.gripper_timeout_s:
            return []
        p, v = self.fingers()
        self.last_grasped = (not a.gripper_open) and gripper.grasped(p, np.zeros(2), cfg.gripper)
        a.timings["execution_s"] = now_s - a.start_s
        err = self._remaining_error()
        reached = err is not None and err["position_m"] <= cfg.reached_m and err["rotation_deg"] <= cfg.reached_deg
        out = [self._status("succeeded", now_s, "", remaining_error=err, settled_stamp=float(now_s), reached=reached)]
        self.active = None
        return out

    def _commanded(self, a: _Active, t_s: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(q, dq, ddq) (7,) each that the trajectory sent for a commands at time t_s (s, the node's
        clock), a brake before its plan included; clamped to the trajectory's first and last point."""
        g = a.sent
        if a.replaced is not None and a.replaced.sent is not None and t_s < a.sent_s + g.times_s[0]:
            return self._commanded(a.replaced, t_s)  # the controller still blends out of the replaced motion
        t = float(np.clip(t_s - a.sent_s, g.times_s[0], g.times_s[-1]))
        return tuple(np.array([np.interp(t, g.times_s, x[:, j]) for j in range(7)]) for x in (g.positions, g.velocities, g.accelerations))

    def _brake(self, a: _Active, t_s: float) -> JointTrajectory:
        """A jerk-limited stop from a's commanded state at t_s (times from 0 at t_s); at rest where
        the arm is (held at the set point) when a's arm no longer moves (gripper phase, dry run)."""
        if a.plan is None or a.sent is None or a.phase != "arm" or self.config.dry_run:
            q = self._arm_target if self._arm_target is not None else self.q()
            return JointTrajectory(np.array([0.0]), q[None].copy(), np.zeros((1, 7)), np.zeros((1, 7)))
        q, dq, ddq = self._commanded(a, t_s)
        try:
            return stopping(q, dq, ddq)
        except TrajectoryError:
            return JointTrajectory(np.array([0.0, 0.2]), np.stack([q, q]), np.zeros((2, 7)), np.zeros((2, 7)))

    def _end_replaced(self, a: _Active, now_s: float, by: str) -> list:
        """a ends "stopped", replaced by action `by`; fingers still moving stop where they are."""
        out: list = []
        if a.phase == "gripper":
            p, _ = self.fingers()
            out.append(HandGoal(np.array([0.05]), np.full((1, 2), float(np.mean(p)))))
            self._hand_target_m = float(np.mean(p))
        out.append(self._status("stopped", now_s, f"preempted by action {by!r}", action_id=a.id, remaining_error=self._remaining_error()))
        self.active = None
        return out

    def _stalled(self, a: _Active) -> bool:
        """The joints stayed within stall_rad over the last stall_window_s (it takes a full window)."""
        cfg = self.config
        if not a.after_end or a.after_end[-1][0] - a.after_end[0][0] < 0.9 * cfg.stall_window_s:
            return False
        q = np.stack([q for _, q in a.after_end])
        return bool(np.max(q.max(axis=0) - q.min(axis=0)) < cfg.stall_rad)

    def _fingers_still(self) -> bool:
        _, v = self.fingers()
        return bool(np.all(np.abs(v) < self.config.gripper.still_mps))

    def _fail_keep(self, now_s, reason, err) -> list:
        out = [self._status("failed", now_s, reason, remaining_error=err, settled_stamp=None)]
        self.active = None
        return out

    # ---- stop ---------------------------------------------------------------------------------
    def stop(self, now_s: float) -> list:
        """Halt at once: a jerk-limited stop from the commanded state, then hold. Returns outputs."""
        a = self.active
        out: list = []
        if a is not None and a.plan is not None and a.phase == "arm" and not self.config.dry_run:
            # Start the stop from where the commanded motion will be a little later, so that the
            # message's transport delay never makes the controller step backwards.
            lookahead_s = 0.03
            st = self._brake(a, now_s + lookahead_s)
            pos = np.clip(st.positions, franka.Q_MIN, franka.Q_MAX)
            out.append(ArmGoal(st.times_s + lookahead_s, pos, st.velocities, st.accelerations))
            self._arm_target = pos[-1].copy()
        elif a is not None and a.phase == "gripper":
            p, _ = self.fingers()
            out.append(HandGoal(np.array([0.05]), np.full((1, 2), float(np.mean(p)))))
            self._hand_target_m = float(np.mean(p))
        aid = a.id if a is not None else self._last_id
        out.append(self._status("stopped", now_s, "stop requested", action_id=aid, remaining_error=self._remaining_error()))
        self.active = None
        return out
