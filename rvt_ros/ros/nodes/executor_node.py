"""executor_node: keyframe actions (/rvt/action) -> arm and hand JointTrajectory goals.

A thin adapter of rvt_ros.control.executor.Executor (all logic, no ROS). Subscribes /rvt/action
(JSON, msg_schemas/keyframe_action), /joint_states (partial messages merged by name) and /rvt/points
(PointCloud2 x, y, z float32 [+ rgb]); publishes the two trajectory topics, /executor/planned_path
(Marker LINE_STRIP of the tool path) and /executor/status (latched JSON at each transition);
serves /executor/stop (Trigger: jerk-limited stop, then hold).

`backend` picks topic defaults: "sim" and "ros2_control" both speak the joint_trajectory_controller
topic interface (the sim emulates it), so a real Panda only needs the controller topic parameters.

Parameters: backend ("sim" | "ros2_control"); arm_topic, hand_topic (default: the backend's);
action_topic (/rvt/action), joint_states_topic (/joint_states), points_topic (/rvt/points);
dry_run (false: plan and publish the path, never move); speed_scale, accel_scale, jerk_scale
(fractions of the Franka limits; control.trajectory.Limits); workspace_center, workspace_size (the
sim table cube) and workspace_margin_m; max_translation_m and max_rotation_deg: per-keyframe jump
caps (control.safety.SafetyConfig); approach_m (along the tool axis) and safe_height_m (detours;
control.planner.PlannerConfig); send_accelerations (false: positions + velocities, cubic
interpolation); tick_hz (100, done detection); use_sim_time. The defaults are those dataclasses'
(`ros2 param get /executor_node NAME` shows the value in use).
The first joint state publishes an idle status with reason "ready: joint states received".
"""
from __future__ import annotations

import json
import threading
from concurrent.futures import ThreadPoolExecutor

import numpy as np
from builtin_interfaces.msg import Duration
from geometry_msgs.msg import Point
from sensor_msgs.msg import JointState, PointCloud2
from std_msgs.msg import String
from std_srvs.srv import Trigger
from trajectory_msgs.msg import JointTrajectory, JointTrajectoryPoint
from visualization_msgs.msg import Marker

from rvt_ros.control.executor import ArmGoal, Executor, ExecutorConfig, HandGoal, PathMarker, Status
from rvt_ros.control.planner import PlannerConfig
from rvt_ros.control.safety import SafetyConfig
from rvt_ros.control.trajectory import Limits
from rvt_ros.core import topics
from rvt_ros.core.franka import BASE_FRAME
from rvt_ros.core.workspace import Workspace
from rvt_ros.ros.common import json_msg, run
from rvt_ros.ros.diagnostics import ERROR, OK, WARN, Counter, Diagnostics, Health, Rate
from rvt_ros.ros.nodes.managed import FAILURE, SUCCESS, ManagedNode
from rvt_ros.ros.nodes.pointcloud import cloud_to_points
from rvt_ros.ros.qos import LATCHED, RELIABLE, RELIABLE_SHALLOW

BACKENDS = {
    "sim": (topics.ARM_TRAJECTORY, topics.HAND_TRAJECTORY),
    "ros2_control": (topics.ARM_TRAJECTORY, topics.HAND_TRAJECTORY),
}

def _duration(t: float) -> Duration:
    ns = int(round(t * 1e9))
    return Duration(sec=ns // 1_000_000_000, nanosec=ns % 1_000_000_000)


class ExecutorNode(ManagedNode):
    def __init__(self):
        super().__init__("executor_node")
        P = self.declare_parameter
        # the library's defaults, written once in its config dataclasses
        safety, planner, limits = SafetyConfig(), PlannerConfig(), Limits()
        P("backend", "sim")
        P("arm_topic", "")
        P("hand_topic", "")
        P("action_topic", topics.ACTION)
        P("joint_states_topic", topics.JOINT_STATES)
        P("points_topic", topics.POINTS)
        P("dry_run", False)
        P("speed_scale", limits.speed_scale)
        P("accel_scale", limits.accel_scale)
        P("jerk_scale", limits.jerk_scale)
        P("workspace_center", [float(c) for c in safety.workspace.center])
        P("workspace_size", float(safety.workspace.size))
        P("workspace_margin_m", safety.margin_m)
        P("max_translation_m", safety.max_translation_m)
        P("max_rotation_deg", safety.max_rotation_deg)
        P("approach_m", planner.approach_m)
        P("safe_height_m", planner.safe_height_m)
        P("send_accelerations", False)
        P("tick_hz", 100.0)
        g = lambda k: self.get_parameter(k).value  # noqa: E731

        backend = g("backend")
        if backend not in BACKENDS:
            raise ValueError(f"backend must be one of {sorted(BACKENDS)}, got {backend!r}")
        arm_topic = g("arm_topic") or BACKENDS[backend][0]
        hand_topic = g("hand_topic") or BACKENDS[backend][1]
        self.send_acc = bool(g("send_accelerations"))
        self.ex: Executor | None = None  # made by configure
        self.error: str | None = None  # why configure failed
        self.lock = threading.Lock()
        # Actions are planned in this thread, one at a time in arrival order, while the node's one
        # callback thread goes on with the clock, the joint states and the ticks (Executor(clock=)).
        self.planning = ThreadPoolExecutor(max_workers=1, thread_name_prefix="planning")
        # A stop that comes while an action is planned: the callback thread must not wait for the
        # plan, so whoever holds the lock next (the planning thread, or the tick) halts the arm.
        self.stop_requested = threading.Event()
        self.pub_arm = self.create_publisher(JointTrajectory, arm_topic, RELIABLE)
        self.pub_hand = self.create_publisher(JointTrajectory, hand_topic, RELIABLE)
        self.pub_status = self.create_publisher(String, topics.EXECUTOR_STATUS, LATCHED)
        self.pub_path = self.create_publisher(Marker, topics.PLANNED_PATH, RELIABLE)
        self.create_subscription(String, g("action_topic"), self.on_action, RELIABLE)
        self.create_subscription(JointState, g("joint_states_topic"), self.on_joints, RELIABLE)
        self.create_subscription(PointCloud2, g("points_topic"), self.on_points, RELIABLE_SHALLOW)
        self.create_service(Trigger, topics.EXECUTOR_STOP, self.on_stop)
        self.create_timer(1.0 / g("tick_hz"), self.on_tick)
        self.joints_rate = Rate()
        self.counts = Counter()
        self.last_final: dict | None = None
        self.diagnostics = Diagnostics(self, self.diagnose, "keyframe executor")
        self.get_logger().info(f"executor: backend {backend}, arm {arm_topic}, hand {hand_topic}")
        self.autostart()

    # --- lifecycle ------------------------------------------------------------------------------
    def on_configure(self, state):
        """Build the executor from the parameters (IK, limits, safety) and warm its planner up."""
        g = lambda k: self.get_parameter(k).value  # noqa: E731
        limits = Limits(speed_scale=g("speed_scale"), accel_scale=g("accel_scale"), jerk_scale=g("jerk_scale"))
        try:
            cfg = ExecutorConfig(
                safety=SafetyConfig(
                    workspace=Workspace(center=tuple(g("workspace_center")), size=g("workspace_size")),
                    margin_m=g("workspace_margin_m"),
                    max_translation_m=g("max_translation_m"),
                    max_rotation_deg=g("max_rotation_deg"),
                ),
                planner=PlannerConfig(approach_m=g("approach_m"), safe_height_m=g("safe_height_m"), limits=limits),
                dry_run=bool(g("dry_run")),
            )
            ex = Executor(cfg, clock=self.now)  # the node's clock runs on while it plans
            ex.warm_up()
        except (ValueError, TypeError) as e:
            self.error = f"cannot configure the executor: {e}"
            self.get_logger().error(self.error)
            return FAILURE
        self.error = None
        with self.lock:
            self.ex = ex
        self.get_logger().info(f"executor configured: dry_run {cfg.dry_run}")
        return SUCCESS

    def on_deactivate(self, state):
        """Brake the arm (jerk-limited) if it moves; actions are refused from here on."""
        with self.lock:
            outs = self.ex.stop(self.now()) if self.ex.active is not None else []
        self.emit(outs)
        return super().on_deactivate(state)

    def transitioned(self) -> None:
        """The idle status of the state reached (none while an action runs: its own says enough)."""
        ex = self.ex
        if ex is None:
            if self.error is not None:  # no executor to speak for it: the failure, on the status topic
                self.pub_status.publish(json_msg("executor_status", {"id": "", "state": "failed", "reason": self.error, "stamp": self.now(),
                                                                     "lifecycle": self.lifecycle_state()}))
            return
        if ex.active is not None:
            return
        lifecycle = self.lifecycle_state()
        if lifecycle == "active":
            reason = "ready: joint states received" if ex.has_state else "waiting for joint states"
        else:
            reason = f"{lifecycle}: no action is taken"
        self.emit([ex.idle_status(self.now(), reason)])

    def on_cleanup(self, state):
        with self.lock:
            self.ex = None
        return SUCCESS

    def now(self) -> float:
        return self.get_clock().now().nanoseconds * 1e-9

    def close(self) -> None:
        self.planning.shutdown(wait=True, cancel_futures=True)

    # --- inputs ---------------------------------------------------------------------------------
    def on_joints(self, msg: JointState) -> None:
        self.joints_rate.tick()
        if self.ex is None:
            return
        ready = self.ex.has_state
        self.ex.joint_state(list(msg.name), list(msg.position), list(msg.velocity), self.now())
        if not ready and self.ex.has_state and self.ex.active is None and self.lifecycle_state() == "active":
            self.emit([self.ex.idle_status(self.now(), "ready: joint states received")])

    def on_points(self, msg: PointCloud2) -> None:
        if msg.header.frame_id not in ("", BASE_FRAME):
            self.get_logger().error(f"ignored /rvt/points in frame {msg.header.frame_id!r}: expected {BASE_FRAME}")
            return
        if self.ex is None:
            return
        try:
            self.ex.points(cloud_to_points(msg)[0].astype(float))
        except ValueError as e:
            self.get_logger().error(f"ignored /rvt/points: {e}")

    def on_action(self, msg: String) -> None:
        self.planning.submit(self.take_action, msg).add_done_callback(self._log_planning_error)

    def _log_planning_error(self, future) -> None:
        if not future.cancelled() and future.exception() is not None:
            self.get_logger().error(f"planning an action failed: {future.exception()!r}")

    def take_action(self, msg: String) -> None:
        """In the planning thread: validate, plan and send one /rvt/action."""
        with self.lock:
            if self.lifecycle_state() != "active":
                try:
                    aid = str(json.loads(msg.data).get("id", ""))
                except (ValueError, AttributeError):
                    aid = ""
                reason = f"{self.get_name()} is {self.lifecycle_state()}, not active: no action is taken"
                self.pub_status.publish(json_msg("executor_status", {"id": aid, "state": "failed", "reason": reason, "stamp": self.now(),
                                                                     "lifecycle": self.lifecycle_state()}))
                self.get_logger().warn(f"action {aid!r} refused: {reason}")
                self.counts.add("actions_refused_inactive")
                return
            outs = self.ex.action(msg.data, self.now(), on_planning=self.emit)
            self.emit(outs + self._stop_if_requested())  # under the lock: a stop's goal goes out after the plan's

    def _stop_if_requested(self) -> list:
        """With the lock held: the outputs of a stop asked for while the lock was taken, else []."""
        if not self.stop_requested.is_set():
            return []
        self.stop_requested.clear()
        return self.ex.stop(self.now())

    def on_tick(self) -> None:
        if self.ex is None or not self.lock.acquire(blocking=False):
            return  # unconfigured, or planning in progress
        try:
            self.emit(self._stop_if_requested() + self.ex.tick(self.now()))
        finally:
            self.lock.release()

    def on_stop(self, request, response):
        if self.ex is None:
            response.success, response.message = True, "unconfigured: nothing moves"
            return response
        self.stop_requested.set()
        if not self.lock.acquire(blocking=False):
            response.success, response.message = True, "stopping: the action being planned halts as soon as its plan is done"
            return response
        try:
            self.emit(self._stop_if_requested())
        finally:
            self.lock.release()
        response.success, response.message = True, "stopped and holding"
        return response

    # --- outputs --------------------------------------------------------------------------------
    def emit(self, outs: list) -> None:
        for o in outs:
            if isinstance(o, ArmGoal):
                self.pub_arm.publish(self._trajectory(o.joint_names, o.times_s, o.positions, o.velocities, o.accelerations if self.send_acc else None))
            elif isinstance(o, HandGoal):
                self.pub_hand.publish(self._trajectory(o.joint_names, o.times_s, o.positions))
            elif isinstance(o, PathMarker):
                self.pub_path.publish(self._marker(o.points))
            elif isinstance(o, Status):
                m = o.message
                if m["state"] in ("failed", "stopped"):
                    self.get_logger().warn(f"action {m['id']!r}: {m['state']}: {m['reason']}")
                if m["state"] in ("succeeded", "failed", "stopped"):
                    self.counts.add(f"actions_{m['state']}")
                    self.last_final = m
                self.pub_status.publish(json_msg("executor_status", {**m, "lifecycle": self.lifecycle_state()}))

    def diagnose(self) -> Health:
        """ERROR without joint states or with stale ones (actions are refused then); WARN when they
        come slower than 50 Hz; the state and the last action's timings otherwise."""
        age, rate = self.joints_rate.age_s(), self.joints_rate.rate_hz()
        last = self.last_final or {}
        ex, lifecycle = self.ex, self.lifecycle_state()
        values = {"lifecycle": lifecycle, "state": ex.state if ex else "unconfigured", "joint_states_hz": rate, "joint_states_age_s": age,
                  "dry_run": ex.config.dry_run if ex else None,
                  **{f"last_{k}": v for k, v in (last.get("timings") or {}).items()}, **self.counts.snapshot()}
        if self.error is not None:
            return Health(ERROR, self.error, values)
        if lifecycle != "active":
            return Health(WARN, f"{lifecycle}: takes no action" + (f"; {self.transition_refused}" if self.transition_refused else ""), values)
        if age is None:
            return Health(ERROR, "no /joint_states received", values)
        if age > ex.config.stale_joint_states_s:
            return Health(ERROR, f"/joint_states stale: the last came {age:.2f} s ago (actions are refused)", values)
        if rate < 50.0:
            return Health(WARN, f"/joint_states at {rate:.0f} Hz (>= 50 expected)", values)
        return Health(OK, ex.state + (f" ({last['id']!r} {last['state']})" if last else ""), values)

    @staticmethod
    def _trajectory(names, times, positions, velocities=None, accelerations=None) -> JointTrajectory:
        msg = JointTrajectory()  # header stamp 0: start on receipt
        msg.joint_names = list(names)
        for i, t in enumerate(times):
            p = JointTrajectoryPoint()
            p.positions = positions[i].tolist()
            if velocities is not None:
                p.velocities = velocities[i].tolist()
            if accelerations is not None:
                p.accelerations = accelerations[i].tolist()
            p.time_from_start = _duration(float(t))
            msg.points.append(p)
        return msg

    def _marker(self, points: np.ndarray) -> Marker:
        m = Marker()
        m.header.frame_id = BASE_FRAME
        m.header.stamp = self.get_clock().now().to_msg()
        m.ns, m.id, m.type, m.action = "executor", 0, Marker.LINE_STRIP, Marker.ADD
        m.scale.x = 0.005
        m.color.r, m.color.g, m.color.b, m.color.a = 0.1, 0.8, 0.2, 1.0
        m.pose.orientation.w = 1.0
        m.points = [Point(x=float(x), y=float(y), z=float(z)) for x, y, z in points]
        return m


def main(args=None):
    run(ExecutorNode, args)


if __name__ == "__main__":
    main()
