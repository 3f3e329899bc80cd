"""The demo's view of the graph: one rclpy node in its own context, spun in a thread. Its
PolicyGraph (ros.driver) follows the episode; the client keeps what the pictures and the summary
need besides (views, heatmaps, camera frames, joints, the executor's status)."""
from __future__ import annotations

import json
import os
import threading
import time

import numpy as np
import rclpy
from rclpy.executors import MultiThreadedExecutor
from sensor_msgs.msg import Image as ImageMsg
from sensor_msgs.msg import JointState
from std_msgs.msg import String
from std_srvs.srv import Trigger

from rvt_ros.core import franka, topics
from rvt_ros.core.images import decode_image
from rvt_ros.ros.common import stamp_ns
from rvt_ros.ros.driver import PolicyGraph
from rvt_ros.ros.env import node_env
from rvt_ros.ros.qos import LATCHED, RELIABLE, RELIABLE_SHALLOW

CAMERAS = ("front", "left_shoulder", "right_shoulder", "wrist")
#: Frame sets per second asked for the GIF while the arm moves.
GIF_HZ = 5.0
#: Views not (yet) decided from are kept for this much of their stamps' time, s.
VIEWS_KEPT_S = 30.0


class DemoClient:
    """The demo's rclpy node (own context, spun in a thread): everything it needs from the graph."""

    def __init__(self, domain_id: int, cameras=CAMERAS):
        os.environ.update(node_env(domain_id))
        self.context = rclpy.Context()
        rclpy.init(context=self.context)
        self.node = rclpy.create_node("rvt_demo", context=self.context)
        self.lock = threading.Lock()
        self.cameras = tuple(cameras)
        self.executor_status: dict | None = None
        self.views: dict[int, np.ndarray] = {}  # stamp ns -> (5S, S, 3) uint8 RGB, the newest 64
        self.heatmaps: dict[int, np.ndarray] = {}  # stamp ns -> (5S, S)
        self.views_config: dict | None = None
        self.front: list[tuple[float, np.ndarray]] = []  # (stamp s, rgb) for the GIF
        self.frame_set: tuple[int, dict] | None = None  # the first complete frame set
        self._partial: dict[int, dict] = {}
        self.joints: list[tuple[float, np.ndarray]] = []  # (wall, arm q), ~20 Hz
        self.executor = MultiThreadedExecutor(num_threads=2, context=self.context)
        self.graph = PolicyGraph(self.node, self.executor, spun_elsewhere=True)
        s = self.node.create_subscription
        s(String, topics.EXECUTOR_STATUS, self._on_executor, LATCHED)
        s(String, topics.VIRTUAL_VIEWS_CONFIG, self._on_views_config, LATCHED)
        s(ImageMsg, topics.VIRTUAL_VIEWS, self._on_views, RELIABLE_SHALLOW)
        s(ImageMsg, topics.HEATMAPS, self._on_heatmaps, RELIABLE_SHALLOW)
        s(JointState, topics.JOINT_STATES, self._on_joints, RELIABLE)
        for name in self.cameras:
            for kind in ("color", "depth"):
                s(ImageMsg, topics.camera_topic(name, kind), lambda m, n=name, k=kind: self._on_image(n, k, m), RELIABLE_SHALLOW)
        # The cameras render on request (sim_demo): frames for the GIF are asked for while the arm
        # moves, and until the first views, never while the policy decides.
        self.capture = self.node.create_client(Trigger, topics.CAMERA_CAPTURE)
        self._capturing = None
        self.node.create_timer(1.0 / GIF_HZ, self._on_capture_timer)
        self.executor.add_node(self.node)
        self.thread = threading.Thread(target=self.executor.spin, daemon=True)
        self.thread.start()

    def close(self) -> None:
        self.executor.shutdown()
        self.thread.join(timeout=5.0)
        self.node.destroy_node()
        rclpy.shutdown(context=self.context)

    # ---- callbacks --------------------------------------------------------------------------
    def _on_capture_timer(self) -> None:
        with self.lock:
            moving = (self.executor_status or {}).get("state") == "executing"
            wanted = moving or not self.views
        if wanted:
            self.request_frame()

    def request_frame(self) -> None:
        """Ask the cameras for a frame set (one at a time): the GIF's frames, the episode's end state."""
        if self.capture.service_is_ready() and (self._capturing is None or self._capturing.done()):
            self._capturing = self.capture.call_async(Trigger.Request())

    def _on_executor(self, msg) -> None:
        with self.lock:
            self.executor_status = json.loads(msg.data)

    def _on_views_config(self, msg) -> None:
        with self.lock:
            self.views_config = json.loads(msg.data)

    def _on_views(self, msg) -> None:
        # Only the RGB channels, as uint8. The views of each decision (those with heatmaps) stay for
        # the step pictures; the others for VIEWS_KEPT_S of stamps, so that a decision's views are
        # still here when its heatmaps arrive, even after a decision of seconds on a loaded machine.
        rgb = (np.clip(decode_image(msg)[..., :3], 0.0, 1.0) * 255).astype(np.uint8)
        stamp = stamp_ns(msg.header.stamp)
        with self.lock:
            self.views[stamp] = rgb
            for k in [k for k in self.views if k not in self.heatmaps and k < stamp - VIEWS_KEPT_S * 1e9]:
                self.views.pop(k)

    def _on_heatmaps(self, msg) -> None:
        with self.lock:
            self.heatmaps[stamp_ns(msg.header.stamp)] = decode_image(msg)

    def _on_joints(self, msg) -> None:
        now = time.monotonic()
        with self.lock:
            if self.joints and now - self.joints[-1][0] < 0.05:
                return
            d = dict(zip(msg.name, msg.position))
            try:
                self.joints.append((now, np.array([d[j] for j in franka.ARM_JOINTS])))
            except KeyError:
                return

    def _on_image(self, camera: str, kind: str, msg) -> None:
        key = stamp_ns(msg.header.stamp)
        with self.lock:
            if camera == "front" and kind == "color":
                self.front.append((key * 1e-9, decode_image(msg)))
            if self.frame_set is not None:
                return
            got = self._partial.setdefault(key, {})
            got[(camera, kind)] = decode_image(msg)
            if len(got) == 2 * len(self.cameras):
                self.frame_set = (key, got)
                self._partial.clear()
            while len(self._partial) > 16:
                self._partial.pop(min(self._partial))

    # ---- queries ----------------------------------------------------------------------------
    def arm_speed(self, window_s: float = 1.0) -> float | None:
        """Max |dq|/dt (rad/s) over the last window_s of /joint_states (None without samples)."""
        with self.lock:
            samples = list(self.joints)
        if len(samples) < 2:
            return None
        t_end = samples[-1][0]
        recent = [s for s in samples if s[0] >= t_end - window_s]
        if len(recent) < 2:
            recent = samples[-2:]
        return float(max(np.abs(b[1] - a[1]).max() / max(b[0] - a[0], 1e-6) for a, b in zip(recent, recent[1:])))
