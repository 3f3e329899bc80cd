"""The simulated cameras' side of the contract, for every node that renders them (camera_node,
maniskill_node): the `cameras`, `width` and `height` parameters, and per camera <name>
/cameras/<name>/color/image_raw (rgb8), /cameras/<name>/depth/image_raw (32FC1 m, NaN = no
return), /cameras/<name>/camera_info and /cameras/<name>/pose (PoseStamped, panda_link0 <-
<name>_optical_frame), the last two latched. Every image of a frame set carries its state's stamp.
After each frame set, /cameras/status (latched JSON, msg_schemas/camera_status) says how long it
waited for its state, rendered and took to publish.
"""
from __future__ import annotations

import functools
import time

import numpy as np
from geometry_msgs.msg import PoseStamped
from rcl_interfaces.msg import ParameterDescriptor
from rclpy.node import Node
from sensor_msgs.msg import CameraInfo, Image
from std_msgs.msg import String

from rvt_ros.core import topics
from rvt_ros.ros.common import json_msg, numpy_to_image, pose_stamped, sec_to_stamp
from rvt_ros.ros.qos import LATCHED, RELIABLE_SHALLOW
from rvt_ros.sim.camera import CAMERA_NAMES, CameraSpec, Frame, camera_specs


def camera_info(spec: CameraSpec, K: np.ndarray, stamp) -> CameraInfo:
    msg = CameraInfo()
    msg.header.stamp = stamp
    msg.header.frame_id = spec.optical_frame
    msg.width, msg.height = spec.width, spec.height
    msg.distortion_model = "plumb_bob"
    msg.d = [0.0] * 5
    msg.k = K.reshape(-1).tolist()
    msg.r = np.eye(3).reshape(-1).tolist()
    P = np.zeros((3, 4))
    P[:, :3] = K
    msg.p = P.reshape(-1).tolist()
    return msg


def declare_cameras(node: Node) -> list[CameraSpec]:
    """Declare `cameras` (list of names, or "a,b" text; default all of CAMERA_NAMES), `width` and
    `height` (int, 128) on `node`; returns their specs. Unknown names and sizes are logged and
    replaced by the defaults."""
    node.declare_parameter(
        "cameras", list(CAMERA_NAMES),
        ParameterDescriptor(description="camera names (list, or comma-separated string)", dynamic_typing=True),
    )
    node.declare_parameter("width", 128)
    node.declare_parameter("height", 128)
    names = node.get_parameter("cameras").value
    if isinstance(names, str):
        names = [n.strip() for n in names.strip("[]").split(",") if n.strip()]
    names = [str(n) for n in (names or [])]
    unknown = [n for n in names if n not in CAMERA_NAMES]
    names = [n for n in names if n in CAMERA_NAMES]
    if unknown or not names:
        names = names or list(CAMERA_NAMES)
        node.get_logger().error(f"unknown cameras {unknown} (known: {list(CAMERA_NAMES)}); serving {names}")
    width, height = int(node.get_parameter("width").value), int(node.get_parameter("height").value)
    if width < 1 or height < 1:
        node.get_logger().error(f"image size {width}x{height} is not positive; using 128x128")
        width, height = 128, 128
    return camera_specs(names, width, height)


class CameraPublishers:
    """The four topics of each camera in `specs` and /cameras/status; `publish` sends one frame set."""

    def __init__(self, node: Node, specs: list[CameraSpec]):
        self.node = node
        self.specs = specs
        self.frame_sets = 0
        self.status = node.create_publisher(String, topics.CAMERA_STATUS, LATCHED)
        self.pubs = {}
        for spec in specs:
            topic = functools.partial(topics.camera_topic, spec.name)
            self.pubs[spec.name] = (
                node.create_publisher(Image, topic("color"), RELIABLE_SHALLOW),
                node.create_publisher(Image, topic("depth"), RELIABLE_SHALLOW),
                node.create_publisher(CameraInfo, topic("camera_info"), LATCHED),
                node.create_publisher(PoseStamped, topic("pose"), LATCHED),
            )

    def publish(self, frames: dict[str, Frame], time_s: float, render_ms: float, state_wait_ms: float | None = None) -> None:
        """Send the frame set `frames` of the state at sim time `time_s` (s), then its /cameras/status.
        render_ms: wall ms its rendering took; state_wait_ms: wall ms from the capture request to the
        start of rendering (None: rendered at the node's rate, not asked for)."""
        start = time.perf_counter()
        stamp = sec_to_stamp(time_s)
        for spec in self.specs:
            f = frames[spec.name]
            color, depth, info, pose = self.pubs[spec.name]
            color.publish(numpy_to_image(f.rgb, "rgb8", stamp, spec.optical_frame))
            depth.publish(numpy_to_image(f.depth, "32FC1", stamp, spec.optical_frame))
            info.publish(camera_info(spec, f.K, stamp))
            pose.publish(pose_stamped(f.pose, time_s))
        self.frame_sets += 1
        self.status.publish(json_msg("camera_status", {
            "stamp": self.node.get_clock().now().nanoseconds * 1e-9, "frame_set_stamp": time_s,
            "cameras": [spec.name for spec in self.specs], "trigger": "rate" if state_wait_ms is None else "capture",
            "frame_sets": self.frame_sets, "state_wait_ms": state_wait_ms, "render_ms": render_ms,
            "publish_ms": 1e3 * (time.perf_counter() - start)}))
