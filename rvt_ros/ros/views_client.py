"""rclpy side of `rvt-ros views`: wait for one /rvt/virtual_views image (and its latched config),
asking /cameras/capture for a frame set once a second where that service exists (cameras that
render only on request, as in sim_demo)."""
from __future__ import annotations

import json
import os
import time

import numpy as np
import rclpy
from sensor_msgs.msg import Image
from std_msgs.msg import String
from std_srvs.srv import Trigger

from rvt_ros.core import topics
from rvt_ros.core.images import decode_image
from rvt_ros.ros.common import stamp_to_sec
from rvt_ros.ros.env import node_env
from rvt_ros.ros.qos import LATCHED, RELIABLE_SHALLOW


def receive_views(topic: str = topics.VIRTUAL_VIEWS, timeout_s: float = 30.0) -> tuple[np.ndarray, float, dict | None]:
    """-> (image (V*S, S, C) float32 as published, stamp seconds, renderer config dict or None).

    Raises TimeoutError when no image arrives within timeout_s (is fusion_node running, on this
    ROS_DOMAIN_ID?). The config is whatever /rvt/virtual_views/config held by then."""
    os.environ.update(node_env(None))  # shipped Fast DDS profile + ament prefix; the domain stays as set
    context = rclpy.Context()
    rclpy.init(args=[], context=context)
    node = rclpy.create_node(f"rvt_ros_views_{os.getpid()}", context=context, enable_rosout=False, start_parameter_services=False)
    executor = rclpy.executors.SingleThreadedExecutor(context=context)
    executor.add_node(node)
    got: dict = {}
    node.create_subscription(Image, topic, lambda m: got.setdefault("image", m), RELIABLE_SHALLOW)
    node.create_subscription(String, f"{topic}/config", lambda m: got.__setitem__("config", m), LATCHED)
    capture = node.create_client(Trigger, topics.CAMERA_CAPTURE)
    try:
        deadline = time.monotonic() + timeout_s
        asked = 0.0
        while "image" not in got:
            if time.monotonic() > deadline:
                raise TimeoutError(f"no message on {topic} within {timeout_s:.0f} s (ROS_DOMAIN_ID={os.environ.get('ROS_DOMAIN_ID', '0')})")
            if capture.service_is_ready() and time.monotonic() - asked > 1.0:
                capture.call_async(Trigger.Request())
                asked = time.monotonic()
            executor.spin_once(timeout_sec=0.05)
        for _ in range(10):  # the latched config normally arrived long before; give it a moment anyway
            if "config" in got:
                break
            executor.spin_once(timeout_sec=0.05)
        msg = got["image"]
        config = json.loads(got["config"].data) if "config" in got else None
        return decode_image(msg), stamp_to_sec(msg.header.stamp), config
    finally:
        executor.shutdown()
        node.destroy_node()
        rclpy.shutdown(context=context)
