"""The ROS side of rvt_ros.episode.loop.EpisodeLoop, shared by policy_node and expert_node.

Subscribes /rvt/command (std_msgs/String), /sim/episode (latched), /joint_states, /executor/status
(via ObservationWaiter); publishes /rvt/action (schema keyframe_action) and /rvt/status (latched,
schema policy_status) at each transition; serves /rvt/stop (std_srvs/Trigger). A valid command
while an episode runs preempts it: the running one ends "stopped" (reason "preempted by command
..."), the executor is asked to stop, and the new one starts from a frame set taken after the
command. A command refused (empty, malformed, one the policy cannot act on) changes nothing.
A new scene on /sim/episode (a reset) stops a running loop and leaves the node idle on it; the status's
episode_start_stamp says which scene the node has heard of, so a client that resets the sim can send
its command once the reset was heard (views before the scene's start are never used).

A managed node (ros.nodes.managed): it takes commands only while active; deactivate ends a
running episode ("stopped", the arm braked); /rvt/status says the lifecycle state.

A subclass supplies the decider and calls `observation(stamp_s, build)` when a frame set (or views)
stamped stamp_s arrives; build() -> Observation runs only if the loop wants that stamp, and may raise
ObservationRejected(reason) to wait for the next one. Timeouts are on the node's clock (sim time).

Parameters (shared): views_timeout_s (10: no usable frame set after settling -> failed),
executor_timeout_s (120: no final executor status -> failed), capture_service ("/cameras/capture"; "none": do not ask).
"""
from __future__ import annotations

import contextlib
import threading
import time
from collections import deque

from rclpy.callback_groups import MutuallyExclusiveCallbackGroup, ReentrantCallbackGroup
from sensor_msgs.msg import JointState
from std_msgs.msg import String
from std_srvs.srv import Trigger

from rvt_ros.core import franka, topics
from rvt_ros.episode.loop import EpisodeLoop, Observation
from rvt_ros.policy.text import TextEncoderError, validate_command
from rvt_ros.ros.common import json_msg, parse_json_msg
from rvt_ros.ros.diagnostics import ERROR, OK, WARN, Counter, Diagnostics, Health
from rvt_ros.ros.nodes.managed import SUCCESS, ManagedNode
from rvt_ros.ros.nodes.observation import ObservationWaiter
from rvt_ros.ros.qos import LATCHED, RELIABLE

#: /rvt/status's fields about how the model computes (EpisodeNode.inference)
INFERENCE_FIELDS = ("precision", "cpu_capability", "torch_threads", "realtime_priority")
NO_EXECUTOR = "no executor subscribed to /rvt/action yet: the action would be lost"


class ObservationRejected(ValueError):
    """This frame set cannot be decided on (malformed, or its state is unknown); wait for the next."""


class EpisodeNode(ManagedNode):
    source = "policy"

    def __init__(self, name: str):
        super().__init__(name)
        self.declare_parameter("views_timeout_s", 10.0)
        self.declare_parameter("executor_timeout_s", 120.0)
        self.declare_parameter("capture_service", topics.CAMERA_CAPTURE)
        p = lambda k: self.get_parameter(k).value  # noqa: E731
        self.views_timeout_s = float(p("views_timeout_s"))
        self.executor_timeout_s = float(p("executor_timeout_s"))

        self.lock = threading.RLock()
        self.loop: EpisodeLoop | None = None
        self.error: str | None = None  # set by a subclass that cannot act at all
        self.episode: dict | None = None
        self.loop_episode_key = None
        self.loop_start_s = 0.0
        self.fingers_m = [franka.FINGER_MAX_M] * 2
        self.phase_since = 0.0  # node clock when the current wait began
        self.last_status: dict = {}
        self.last_latency_s: float | None = None
        self.last_timings: dict[str, float] = {}  # the last decision's stages, wall s (/rvt/status timings)
        self.sent_ids: deque = deque(maxlen=50)  # the ids of the actions this node sent
        self.obs_group = MutuallyExclusiveCallbackGroup()  # decisions, one at a time
        cb = ReentrantCallbackGroup()
        self.pub_action = self.create_publisher(String, topics.ACTION, RELIABLE)
        self.pub_status = self.create_publisher(String, topics.POLICY_STATUS, LATCHED)
        self.waiter = ObservationWaiter(self, cb, capture_service=str(p("capture_service")))
        self.create_subscription(String, topics.COMMAND, self.on_command, RELIABLE, callback_group=cb)
        self.create_subscription(String, topics.EPISODE, self.on_episode, LATCHED, callback_group=cb)
        self.create_subscription(JointState, topics.JOINT_STATES, self.on_joints, RELIABLE, callback_group=cb)
        self.create_service(Trigger, topics.POLICY_STOP, self.on_stop, callback_group=cb)
        self.executor_stop = self.create_client(Trigger, topics.EXECUTOR_STOP, callback_group=cb)
        self.create_timer(0.1, self.on_timer, callback_group=cb)
        self.counts = Counter()
        self.diagnostics = Diagnostics(self, self.diagnose, "episode loop", callback_group=cb)

    # ---- to be provided by subclasses --------------------------------------------------------------
    def make_decider(self):
        raise NotImplementedError

    @property
    def max_steps(self) -> int:
        raise NotImplementedError

    def checkpoint_name(self) -> str:
        return ""

    def interpret(self, text: str) -> tuple[str | None, str]:
        """A (valid) command in the current scene -> (why this node will not act on it, or None;
        the words its decider gets in the command's place)."""
        return None, text

    def published(self, action: dict, obs: Observation) -> None:
        """Hook after /rvt/action went out (policy_node: target pose, heatmaps)."""

    def decider_timings(self) -> dict[str, float]:
        """Wall s of the last decision's own stages (policy_node: the agent's); {} if none."""
        return {}

    def deciding(self):
        """A context manager around each decision (policy_node: the model under real-time scheduling)."""
        return contextlib.nullcontext()

    def inference(self) -> dict:
        """/rvt/status's precision, cpu_capability, torch_threads and realtime_priority of the model that decides (None: no model, or off)."""
        return dict.fromkeys(INFERENCE_FIELDS)

    # ---- helpers -----------------------------------------------------------------------------------
    def now_s(self) -> float:
        return self.get_clock().now().nanoseconds * 1e-9

    def publish_status(self, state: str | None = None, reason: str | None = None) -> None:
        loop = self.loop
        if state is None:
            state = loop.state if loop is not None else ("error" if self.error else "idle")
        if reason is None:
            reason = loop.reason if loop is not None else (self.error or "")
        last = loop.records[-1] if loop is not None and loop.records else None
        msg = {
            "state": state,
            "reason": reason,
            "stamp": self.now_s(),
            "step": loop.step if loop is not None else 0,
            "max_steps": int(loop.max_steps if loop is not None else max(1, self.max_steps)),
            "command": loop.command if loop is not None else "",
            "acted_on": loop.acted_on if loop is not None else "",
            "source": self.source,
            "action_id": last.action["id"] if last else "",
            "observation_stamp": last.observation_stamp if last else None,
            "settled_stamp": loop.observation_after if loop is not None else None,
            "decision_latency_s": self.last_latency_s,
            "checkpoint": self.checkpoint_name(),
            **self.inference(),
            "episode_start_stamp": self.episode.get("start_stamp") if self.episode else None,
            "lifecycle": self.lifecycle_state(),
            "timings": self.last_timings,
        }
        self.last_status = msg
        if reason.startswith("rejected command") or reason.startswith("command refused"):
            self.counts.add("commands_refused")
        elif reason.startswith("rejected views"):
            self.counts.add("views_rejected")
        self.pub_status.publish(json_msg("policy_status", msg))
        if state in ("failed", "error") or (reason and state == "idle"):
            self.get_logger().warning(f"{state}: {reason}")
        elif state in ("succeeded", "stopped"):
            self.get_logger().info(f"{state}: {reason}")

    def diagnose(self) -> Health:
        """ERROR when the node cannot act; WARN while it is not active, or holds an action for want
        of an executor."""
        st = dict(self.last_status)
        lifecycle = self.lifecycle_state()
        values = {"lifecycle": lifecycle, "state": st.get("state", "starting"), "step": st.get("step", 0), "command": st.get("command", ""),
                  "decision_latency_s": st.get("decision_latency_s"), "checkpoint": self.checkpoint_name(), **self.counts.snapshot()}
        if self.error is not None:
            return Health(ERROR, self.error, values)
        if lifecycle != "active":
            return Health(WARN, f"{lifecycle}: takes no command" + (f"; {self.transition_refused}" if self.transition_refused else ""), values)
        if st.get("reason") == NO_EXECUTOR:
            return Health(WARN, NO_EXECUTOR, values)
        return Health(OK, f"{values['state']}" + (f": {values['command']!r}, step {values['step']}" if values["command"] else ""), values)

    def _episode_key(self, ep: dict | None):
        return None if ep is None else (ep["task"], ep["variation"], ep["seed"], ep.get("start_stamp"))

    def _fresh_success(self, ep: dict | None) -> bool:
        """Success of this loop's episode, reported after the command (not a scene solved before)."""
        return bool(ep and ep["success"] and self._episode_key(ep) == self.loop_episode_key
                    and ep["stamp"] >= self.loop_start_s - 1e-6)

    # ---- inputs ------------------------------------------------------------------------------------
    def on_joints(self, msg: JointState) -> None:
        names = list(msg.name)
        try:
            self.fingers_m = [float(msg.position[names.index(j)]) for j in franka.FINGER_JOINTS]
        except (ValueError, IndexError):
            pass  # a partial message without the fingers

    def on_episode(self, msg: String) -> None:
        ep = parse_json_msg(self.get_logger(), "sim_episode", msg, topics.EPISODE)
        if ep is None:
            return
        with self.lock:
            new_scene = self._episode_key(ep) != self._episode_key(self.episode)
            self.episode = ep
            loop = self.loop
            if loop is not None and loop.running:
                now = self.now_s()
                if self.loop_episode_key is None:  # the first episode seen since the command
                    self.loop_episode_key = self._episode_key(ep)
                if self._episode_key(ep) != self.loop_episode_key:
                    if float(ep.get("start_stamp", ep["stamp"])) <= self.loop_start_s:
                        # a reset from before the command, heard only now: it is this loop's episode
                        self.loop_episode_key = self._episode_key(ep)
                        return
                    loop.stop("the sim episode changed (reset)", now)
                    self.waiter.cancel()
                    self.publish_status()
                elif self._fresh_success(ep):
                    loop.succeeded(now, "task succeeded (/sim/episode)")
                    self.waiter.cancel()
                    self.publish_status()
            if new_scene and not (self.loop is not None and self.loop.running):
                # the finished loop's outcome belongs to the old scene: idle on the new one, which
                # also tells a client that reset the sim that its reset was heard
                self.loop = None
                self.publish_status()

    def on_command(self, msg: String) -> None:
        with self.lock:
            if self.error is not None:
                self.publish_status("error", f"command refused: {self.error}")
                return
            try:
                text = validate_command(msg.data)
            except TextEncoderError as e:
                self.publish_status(self.loop.state if self.loop and self.loop.running else "idle", f"rejected command: {e}")
                return
            refusal, acted_on = self.interpret(text)
            if refusal:
                self.get_logger().warning(f"command {text!r} refused: {refusal}")
                self.publish_status(self.loop.state if self.loop and self.loop.running else "idle", f"command refused {text!r}: {refusal}")
                return
            if self.lifecycle_state() != "active":
                state = self.lifecycle_state()
                self.publish_status("idle", f"rejected command {text!r}: {self.get_name()} is {state}, not active "
                                    f"(rvt-ros lifecycle {self.get_name()} {'activate' if state == 'inactive' else 'configure'})")
                return
            running = self.loop if self.loop is not None and self.loop.running else None
            busy_with = self.waiter.status["id"] if self.waiter.executor_busy else None
            if running is None and busy_with is not None and busy_with not in self.sent_ids:  # another client's action
                self.publish_status("idle", f"rejected command {text!r}: the executor is busy with action {busy_with!r}")
                return
            try:
                decider = self.make_decider()
            except ValueError as e:
                self.publish_status(running.state if running else "idle", f"rejected command {text!r}: {e}")
                return
            now = self.now_s()
            if running is not None:
                # a new command replaces the running episode (nav2's and ros2_control's rule for a
                # new goal): it ends stopped, the arm brakes, and the new one starts from a fresh view
                self._end_episode(f"preempted by command {text!r}")
            elif busy_with is not None and self.executor_stop.service_is_ready():
                # the last action of an episode that ended (a success seen mid-move): brake it too
                self.executor_stop.call_async(Trigger.Request())
            settled = self.waiter.settled_stamp
            # Views must postdate the settled arm and the scene's reset: this node's sim clock may
            # lag the reset that a client made before sending the command.
            scene_start = float(self.episode.get("start_stamp", now)) if self.episode else now
            start = max(now, scene_start, settled if settled is not None else now)
            self.loop = EpisodeLoop(decider, text, self.max_steps, start_s=start, acted_on=acted_on)
            self.loop_episode_key = self._episode_key(self.episode)
            self.loop_start_s = start
            self.last_latency_s = None
            self.get_logger().info(f"command {text!r}: up to {self.max_steps} keyframes"
                                   + (f", acting on the trained command {acted_on!r}" if acted_on != text else ""))
            self._wait_for_views(now)

    def _wait_for_views(self, now: float) -> None:
        self.phase_since = now
        self.publish_status()
        self.waiter.arm(self.loop.observation_after)

    def observation(self, stamp_s: float, build) -> bool:
        """A frame set stamped stamp_s is here; decide on it if the loop waits for one. True if used."""
        with self.lock:
            loop = self.loop
            if loop is None or not loop.accepts(stamp_s) or not self.waiter.armed:
                self.frame_set_unused(stamp_s)
                return False
            if self.pub_action.get_subscription_count() == 0:
                # DDS drops a reliable message sent before it matched the executor's subscription
                if self.last_status.get("reason") != NO_EXECUTOR:
                    self.publish_status("waiting_for_views", NO_EXECUTOR)
                return False
            if not self.waiter.offer(stamp_s):
                return False
            armed_wall = self.waiter.armed_wall
            arrived = time.perf_counter()
            try:
                obs = build()
            except ObservationRejected as e:
                self.publish_status("waiting_for_views", f"rejected views at {stamp_s:.3f}: {e}")
                self.waiter.arm(loop.observation_after, request_capture=False)
                return False
            built = time.perf_counter()
            now = self.now_s()
            self.publish_status("deciding", "")
            decide_start = time.perf_counter()
            with self.deciding():
                action = loop.decide(obs, now)
            if action is None:
                self.publish_status()
                return False
            decided = time.perf_counter()
            self.waiter.expect(action["id"], self.on_executed)
            self.sent_ids.append(action["id"])
            self.pub_action.publish(json_msg("keyframe_action", action))
            published = time.perf_counter()
            self.last_latency_s = published - armed_wall if armed_wall is not None else None
            self.last_timings = {"wait_views_s": arrived - armed_wall if armed_wall is not None else None,
                                 "capture_request_s": self.waiter.capture_request_s(),
                                 "views_decode_s": built - arrived, "decide_s": decided - decide_start, **self.decider_timings(),
                                 "publish_s": published - decided}
            self.last_timings = {k: v for k, v in self.last_timings.items() if v is not None}
            self.phase_since = self.now_s()
            self.published(action, obs)
            self.publish_status()
            return True

    def frame_set_unused(self, stamp_s: float) -> None:
        """A frame set the waiting loop cannot use (taken before the arm settled): ask for a fresh
        one at once, rather than at the next camera period or the capture retry."""
        loop = self.loop
        if loop is not None and loop.state == "waiting_for_views" and stamp_s <= loop.observation_after:
            self.waiter.retry_capture(after_s=0.05)

    def on_executed(self, status: dict) -> None:
        with self.lock:
            loop = self.loop
            if loop is None or loop.state != "executing":
                return
            now = self.now_s()
            ep = self.episode
            success = self._fresh_success(ep)
            loop.executed(status, now, success)
            if loop.running:
                self._wait_for_views(now)
            else:
                self.publish_status()

    # ---- lifecycle -----------------------------------------------------------------------------
    def transitioned(self) -> None:
        self.publish_status()

    def on_configure(self, state):
        return SUCCESS

    def on_deactivate(self, state):
        """End a running episode (stopped, the arm braked); new commands are refused from here on."""
        self._end_episode("deactivated (lifecycle)")
        return super().on_deactivate(state)

    def on_cleanup(self, state):
        return SUCCESS

    def _end_episode(self, reason: str) -> None:
        with self.lock:
            loop = self.loop
            if loop is None or not loop.running:
                return
            executing = loop.state == "executing"
            loop.stop(reason, self.now_s())
            self.waiter.cancel()
            self.publish_status()
        if executing and self.executor_stop.service_is_ready():
            self.executor_stop.call_async(Trigger.Request())

    def on_stop(self, request, response):
        with self.lock:
            loop = self.loop
            if loop is None or not loop.running:
                response.success, response.message = True, "nothing to stop"
                return response
            executing = loop.state == "executing"
            loop.stop("stop requested (/rvt/stop)", self.now_s())
            self.waiter.cancel()
            self.publish_status()
        if executing and self.executor_stop.service_is_ready():
            self.executor_stop.call_async(Trigger.Request())
        response.success, response.message = True, f"stopped at step {loop.step}"
        return response

    def on_timer(self) -> None:
        with self.lock:
            loop = self.loop
            if loop is None or not loop.running:
                return
            if loop.state == "waiting_for_views":
                self.waiter.retry_capture()
            now = self.now_s()
            waited = now - self.phase_since
            if loop.state == "waiting_for_views" and waited > self.views_timeout_s:
                loop.fail(f"no usable frame set stamped after {loop.observation_after:.3f} within {self.views_timeout_s} s", now)
                self.waiter.cancel()
                self.publish_status()
            elif loop.state == "executing" and waited > self.executor_timeout_s:
                loop.fail(f"the executor reported no result within {self.executor_timeout_s} s", now)
                self.waiter.cancel()
                self.publish_status()
