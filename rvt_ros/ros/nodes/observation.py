"""The observation <-> action pairing rule, shared by policy_node and expert_node.

Each keyframe is decided from a frame set stamped strictly AFTER the executor's `settled_stamp`
for the previous action (or after the command arrived, for the first one). This helper:
- keeps the latched /executor/status and reports the final status (succeeded | failed | stopped)
  of the action it was told to expect (`expect(action_id, on_done)`);
- arms a wait for a frame set after a stamp (`arm(after_s)`), asking /cameras/capture for one at
  once so the decision does not wait for the camera's next periodic frame (when that service
  exists; a real camera simply streams);
- answers whether a frame-set stamp may be used (`offer(stamp_s)`: True once, for the first stamp
  after the armed one).
The loop logic itself is rvt_ros.episode.loop.EpisodeLoop; this is only its ROS side.
"""
from __future__ import annotations

import threading
import time
from typing import Callable

from rclpy.node import Node
from std_msgs.msg import String
from std_srvs.srv import Trigger

from rvt_ros.core import topics
from rvt_ros.ros.common import parse_json_msg
from rvt_ros.ros.qos import LATCHED

FINAL = ("succeeded", "failed", "stopped")


class ObservationWaiter:
    def __init__(self, node: Node, callback_group=None, capture_service: str = topics.CAMERA_CAPTURE,
                 status_topic: str = topics.EXECUTOR_STATUS):
        self.node = node
        self.lock = threading.Lock()
        self.status: dict | None = None  # the last /executor/status
        self.after_s: float | None = None  # armed: waiting for a stamp after this
        self.armed_wall: float | None = None  # perf_counter when armed (decision latency)
        self.requested_wall: float | None = None  # perf_counter of the newest capture request sent
        self._last_capture = 0.0
        self._expect: tuple[str, Callable[[dict], None]] | None = None
        node.create_subscription(String, status_topic, self._on_status, LATCHED, callback_group=callback_group)
        self.capture = (node.create_client(Trigger, capture_service, callback_group=callback_group)
                        if capture_service and capture_service != "none" else None)

    # ---- executor status -----------------------------------------------------------------------
    def _on_status(self, msg: String) -> None:
        status = parse_json_msg(self.node.get_logger(), "executor_status", msg, topics.EXECUTOR_STATUS, throttle_duration_sec=5.0)
        if status is None:
            return
        done = None
        with self.lock:
            self.status = status
            if self._expect is not None and status["id"] == self._expect[0] and status["state"] in FINAL:
                done, self._expect = self._expect[1], None
        if done is not None:
            done(status)

    @property
    def settled_stamp(self) -> float | None:
        s = self.status
        return None if s is None else s.get("settled_stamp")

    @property
    def executor_busy(self) -> bool:
        """The last /executor/status is planning or executing."""
        s = self.status
        return s is not None and s["state"] in ("planning", "executing")

    def expect(self, action_id: str, on_done: Callable[[dict], None]) -> None:
        """Call on_done(status) once when `action_id` reaches a final state. Call BEFORE publishing."""
        with self.lock:
            self._expect = (action_id, on_done)

    def cancel(self) -> None:
        with self.lock:
            self._expect = None
            self.after_s = None

    # ---- frame sets ----------------------------------------------------------------------------
    def arm(self, after_s: float, request_capture: bool = True) -> None:
        """Wait for a frame set stamped after `after_s` (s, the node's clock)."""
        with self.lock:
            self.after_s = float(after_s)
            self.armed_wall = time.perf_counter()
        if request_capture:
            self._request_capture()

    def retry_capture(self, after_s: float = 0.5) -> None:
        """Ask for a frame set again when the armed wait has had none for after_s (wall): a camera
        that renders only on request may have been asked before it had the scene (a reset)."""
        if self.armed and not self.executor_busy and time.perf_counter() - self._last_capture > after_s:
            self._request_capture()

    def _request_capture(self) -> None:
        self._last_capture = time.perf_counter()
        if self.capture is not None and self.capture.service_is_ready():
            self.capture.call_async(Trigger.Request())  # the answer is the frame set itself
            self.requested_wall = time.perf_counter()

    def offer(self, stamp_s: float) -> bool:
        """True (once) when a frame set stamped stamp_s satisfies the armed wait, and no action is
        moving the arm (a preempted one still braking)."""
        with self.lock:
            if self.after_s is None or self.executor_busy:
                return False
            if stamp_s > self.after_s:
                self.after_s = None
                return True
        # A frame set from before settling (the capture raced the clock): ask again. Each stale set
        # asks once, so this ends with the first fresh one.
        self._request_capture()
        return False

    @property
    def armed(self) -> bool:
        return self.after_s is not None

    def capture_request_s(self) -> float | None:
        """Wall s from arming to the newest capture request (a frame set from before settling asks
        again), or None when none was sent since arming."""
        armed, asked = self.armed_wall, self.requested_wall
        return None if armed is None or asked is None or asked < armed else asked - armed
