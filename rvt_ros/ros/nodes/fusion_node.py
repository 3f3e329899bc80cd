"""fusion_node: camera topics -> fused cloud + RVT virtual views.

Subscribes, for each name in `cameras`: /cameras/<name>/color/image_raw (rgb8, bgr8, rgba8, bgra8 or mono8),
/cameras/<name>/depth/image_raw (32FC1 m or 16UC1 mm), /cameras/<name>/camera_info and
/cameras/<name>/pose (PoseStamped base <- optical; both latched).
Publishes, each stamped with the frame set's stamp (its oldest image):
- /rvt/points (PointCloud2 x, y, z, rgb in panda_link0);
- /rvt/virtual_views (Image 32FC7, the 5 views stacked vertically in VIEWS order: height 5*S,
  width S) and /rvt/virtual_views/rgb (rgb8, the views' RGB side by side: height S, width 5*S),
  both rendered only while someone subscribes;
- /rvt/virtual_views/config (latched String JSON: OrthoRenderer.to_config(), schema
  virtual_views_config) so a policy can refuse views that don't match its checkpoint;
- /fusion/status (latched String JSON, schema fusion_status) on every frame set and every second,
  with the last set's wall times: assembly_ms (its first image here -> complete), fuse_ms, render_ms
  and publish_ms (/rvt/points and the views).

Renderer settings: from `checkpoint` (a directory whose config.json has a "renderer" key holding
OrthoRenderer.to_config(), and optionally "cameras"; "" = the shipped one, found as policy_node
finds it), else ("none", the default) from image_size, workspace_center, workspace_size and
splat_radius_px. A bad checkpoint is logged as an error and
reported on /fusion/status (state error, every second); the node then fuses nothing.
Frame sets: see rvt_ros.perception.fusion.FrameSetAssembler (slop_s, stale_after_s, allow_partial).
Staleness compares stamps with this node's clock: run it with use_sim_time under the sim.
"""
from __future__ import annotations

import json
import threading
import time
from collections import OrderedDict
from pathlib import Path

import numpy as np
import torch
from geometry_msgs.msg import PoseStamped
from rclpy.callback_groups import MutuallyExclusiveCallbackGroup
from rclpy.node import Node
from sensor_msgs.msg import CameraInfo, Image, PointCloud2
from std_msgs.msg import String

from rvt_ros.core import topics
from rvt_ros.core.franka import BASE_FRAME
from rvt_ros.core.images import camera_image
from rvt_ros.core.transforms import pose_message_matrix
from rvt_ros.core.workspace import Workspace
from rvt_ros.perception.fusion import FrameSet, FrameSetAssembler, fuse
from rvt_ros.perception.render import OrthoRenderer, rgb_mosaic, stack_views
from rvt_ros.policy.shipped import NO_CHECKPOINT, resolve_checkpoint
from rvt_ros.ros.common import json_msg, numpy_to_image, run, sec_to_stamp, stamp_to_sec
from rvt_ros.ros.diagnostics import ERROR, OK, WARN, Diagnostics, Health, Rate
from rvt_ros.ros.nodes.pointcloud import points_to_cloud
from rvt_ros.ros.qos import LATCHED, RELIABLE, RELIABLE_SHALLOW

DEFAULT_CAMERAS = ["front", "left_shoulder", "right_shoulder", "wrist"]
#: image stamps whose first arrival is kept (for a frame set's assembly_ms): a few sets of four cameras
FIRST_RX_KEPT = 64


def renderer_from_checkpoint(path: str) -> tuple[OrthoRenderer, list[str] | None]:
    """<checkpoint>/config.json -> (OrthoRenderer.from_config(config["renderer"]), config.get("cameras")).
    Raises ValueError with a reason a person can act on."""
    config_path = Path(path) / "config.json"
    if not config_path.is_file():
        raise ValueError(f"checkpoint {path!r}: no config.json there")
    try:
        config = json.loads(config_path.read_text())
    except (OSError, json.JSONDecodeError) as e:
        raise ValueError(f"checkpoint {path!r}: config.json is not readable JSON: {e}") from None
    if not isinstance(config, dict) or "renderer" not in config:
        raise ValueError(f"checkpoint {path!r}: config.json has no 'renderer' key")
    renderer = OrthoRenderer.from_config(config["renderer"])
    cameras = config.get("cameras")
    if cameras is not None:
        # names, or dicts with a "name" (rvt_ros.policy.checkpoint records either)
        names = [c.get("name") if isinstance(c, dict) else c for c in cameras] if isinstance(cameras, list) else None
        if not names or not all(isinstance(n, str) and n for n in names):
            raise ValueError(f"checkpoint {path!r}: 'cameras' must be a non-empty list of names (or dicts with a name), got {cameras!r}")
        cameras = names
    return renderer, cameras


class FusionNode(Node):
    def __init__(self):
        super().__init__("fusion_node")
        self.declare_parameter("cameras", DEFAULT_CAMERAS)
        # "none": the renderer from the parameters below; "" the shipped checkpoint's, as policy_node
        # finds it (the profiles that run a policy say ""); a folder: that checkpoint's
        self.declare_parameter("checkpoint", NO_CHECKPOINT)
        self.declare_parameter("image_size", 220)
        self.declare_parameter("workspace_center", list(Workspace.sim_table().center))
        self.declare_parameter("workspace_size", Workspace.sim_table().size)
        self.declare_parameter("splat_radius_px", 0)
        self.declare_parameter("slop_s", 0.01)
        self.declare_parameter("stale_after_s", 1.0)
        self.declare_parameter("allow_partial", False)
        self.declare_parameter("voxel_size_m", 0.0)
        self.declare_parameter("device", "cpu")
        # One thread: the machine is shared with physics, cameras and the policy.
        self.declare_parameter("torch_threads", 1)
        p = lambda name: self.get_parameter(name).value  # noqa: E731

        self.pub_status = self.create_publisher(String, topics.FUSION_STATUS, LATCHED)
        self.last = {"state": "waiting", "message": "starting", "frame_set_stamp": None, "missing": [], "points": 0, "assembly_ms": None,
                     "fuse_ms": None, "render_ms": None, "publish_ms": None, "views_published": False}
        self.first_rx: OrderedDict[float, float] = OrderedDict()  # image stamp -> perf_counter of its first image here
        self.cam_points: dict[str, int] = {}
        self.lock = threading.Lock()
        self.error = None
        self.frame_rates: dict[str, Rate] = {}  # per camera, its depth images
        self.diagnostics = Diagnostics(self, self.diagnose, "fusion and virtual views", callback_group=MutuallyExclusiveCallbackGroup())
        if int(p("torch_threads")) > 0:
            torch.set_num_threads(int(p("torch_threads")))
        self.device = torch.device(p("device"))
        self.voxel_size_m = float(p("voxel_size_m"))

        cameras = list(p("cameras"))
        try:
            setting = str(p("checkpoint")).strip()
            checkpoint, found = resolve_checkpoint(setting)
            if checkpoint is None and setting != NO_CHECKPOINT:
                raise ValueError(found)
            if checkpoint is not None:
                self.get_logger().info(f"renderer and cameras from checkpoint {checkpoint} ({found})")
                self.renderer, ckpt_cameras = renderer_from_checkpoint(str(checkpoint))
                if ckpt_cameras and ckpt_cameras != cameras:
                    self.get_logger().info(f"cameras from the checkpoint: {ckpt_cameras} (parameter said {cameras})")
                    cameras = ckpt_cameras
            else:
                ws = Workspace(tuple(float(c) for c in p("workspace_center")), float(p("workspace_size")))
                self.renderer = OrthoRenderer(ws, image_size=int(p("image_size")), splat_radius_px=int(p("splat_radius_px")))
            self.assembler = FrameSetAssembler(cameras, slop_s=float(p("slop_s")), stale_after_s=float(p("stale_after_s")), allow_partial=bool(p("allow_partial")))
        except (ValueError, TypeError) as e:
            self.error = str(e)
            self.get_logger().error(f"fusion_node cannot start fusing: {e}")
            self.cameras = cameras
            self.publish_status("error", self.error)
            # still every second, so a late or flaky subscriber sees why (not only the latched copy)
            self.create_timer(1.0, lambda: self.publish_status("error", self.error))
            return
        self.cameras = cameras

        self.pub_points = self.create_publisher(PointCloud2, topics.POINTS, RELIABLE_SHALLOW)
        self.pub_views = self.create_publisher(Image, topics.VIRTUAL_VIEWS, RELIABLE_SHALLOW)
        self.pub_rgb = self.create_publisher(Image, topics.VIRTUAL_VIEWS_RGB, RELIABLE_SHALLOW)
        self.pub_config = self.create_publisher(String, topics.VIRTUAL_VIEWS_CONFIG, LATCHED)
        self.pub_config.publish(json_msg("virtual_views_config", self.renderer.to_config()))

        # All camera callbacks in one mutually exclusive group: a frame set is fused inline, in order.
        group = MutuallyExclusiveCallbackGroup()
        for name in cameras:
            self.create_subscription(Image, topics.camera_topic(name, "color"), lambda m, n=name: self.on_image(n, "color", m), RELIABLE, callback_group=group)
            self.create_subscription(Image, topics.camera_topic(name, "depth"), lambda m, n=name: self.on_image(n, "depth", m), RELIABLE, callback_group=group)
            # camera_info volatile: it matches latched (our sim) and volatile (most real drivers)
            # publishers alike, and both send it with every frame.
            self.create_subscription(CameraInfo, topics.camera_topic(name, "camera_info"), lambda m, n=name: self.on_info(n, m), RELIABLE, callback_group=group)
            self.create_subscription(PoseStamped, topics.camera_topic(name, "pose"), lambda m, n=name: self.on_pose(n, m), LATCHED, callback_group=group)
        self.create_timer(1.0, self.on_timer, callback_group=MutuallyExclusiveCallbackGroup())
        self.get_logger().info(f"fusing {cameras} into {self.renderer}")
        self.publish_status("waiting", self.assembler.health()["message"])

    # ---------------------------------------------------------------- helpers
    def now_s(self) -> float:
        return self.get_clock().now().nanoseconds * 1e-9

    def publish_status(self, state: str, message: str) -> None:
        self.last.update(state=state, message=message)
        now = self.now_s()
        if self.error is None:
            with self.lock:
                health = self.assembler.health(now)
            cameras = health["cameras"]
        else:
            cameras = {n: {"state": "missing", "last_stamp": None, "age_s": None} for n in self.cameras}
        for name, c in cameras.items():
            if name in self.cam_points:
                c["points"] = self.cam_points[name]
        msg = {
            "stamp": now,
            **self.last,
            "cameras": cameras,
            "frame_sets": 0 if self.error else self.assembler.emitted,
            "dropped_stale": 0 if self.error else self.assembler.dropped_stale,
        }
        self.pub_status.publish(json_msg("fusion_status", msg))

    def diagnose(self) -> Health:
        """ERROR when it cannot fuse; WARN while a camera is missing or its newest frame is older
        than twice its period, or the last frame set was partial or empty."""
        values = {"state": self.last["state"], "points": self.last["points"], "fuse_ms": self.last["fuse_ms"],
                  "render_ms": self.last["render_ms"]}
        if self.error is not None:
            return Health(ERROR, self.error, values)
        late = []
        for name in self.cameras:
            rate = self.frame_rates.get(name)
            hz, age = (rate.rate_hz(), rate.age_s()) if rate is not None else (0.0, None)
            values[f"{name}_frames_hz"], values[f"{name}_frame_age_s"] = hz, age
            if age is None:
                late.append(f"{name}: no frame yet")
            elif hz > 0 and age > 2.0 / hz:
                late.append(f"{name}: newest frame {age:.2f} s old at {hz:.1f} Hz")
        if late:
            return Health(WARN, "; ".join(late), values)
        if self.last["state"] in ("partial", "empty"):
            return Health(WARN, self.last["message"], values)
        return Health(OK, self.last["message"], values)

    # ---------------------------------------------------------------- callbacks
    def on_info(self, name: str, msg: CameraInfo) -> None:
        K = np.asarray(msg.k, dtype=float).reshape(3, 3)
        if not (K[0, 0] > 0 and K[1, 1] > 0):
            self.get_logger().error(f"{name}: camera_info has no intrinsics (K = {K.tolist()}); ignored")
            return
        with self.lock:
            self.assembler.set_intrinsics(name, K)
        self.try_fuse()

    def on_pose(self, name: str, msg: PoseStamped) -> None:
        if msg.header.frame_id and msg.header.frame_id != BASE_FRAME:
            self.get_logger().error(f"{name}: pose is in frame {msg.header.frame_id!r}, need {BASE_FRAME!r}; ignored", throttle_duration_sec=5.0)
            return
        with self.lock:
            self.assembler.add_pose(name, stamp_to_sec(msg.header.stamp), pose_message_matrix(msg.pose))
        self.try_fuse()

    def on_image(self, name: str, kind: str, msg: Image) -> None:
        received = time.perf_counter()
        if kind == "depth":
            self.frame_rates.setdefault(name, Rate()).tick()
        try:
            array = camera_image(msg, kind)  # colour -> RGB whatever the driver's encoding
        except ValueError as e:
            self.get_logger().error(f"{name} {kind}: {e}", throttle_duration_sec=5.0)
            return
        stamp, now = stamp_to_sec(msg.header.stamp), self.now_s()
        with self.lock:
            self.first_rx.setdefault(stamp, received)
            while len(self.first_rx) > FIRST_RX_KEPT:
                self.first_rx.popitem(last=False)
            (self.assembler.add_color if kind == "color" else self.assembler.add_depth)(name, stamp, array, now)
        self.try_fuse()

    def on_timer(self) -> None:
        now = self.now_s()
        with self.lock:
            self.assembler.note_time(now)
            health = self.assembler.health(now)
        if health["state"] != "ok":  # a camera problem outranks the last frame set's state
            self.get_logger().warning(health["message"], throttle_duration_sec=5.0)
            self.publish_status(health["state"], health["message"])
        elif self.last["state"] == "waiting":
            self.publish_status("waiting", "cameras ok, waiting for a synchronized frame set")
        else:
            self.publish_status(self.last["state"], self.last["message"])

    # ---------------------------------------------------------------- fusion
    def try_fuse(self) -> None:
        with self.lock:
            dropped = self.assembler.dropped_stale
            frame_set = self.assembler.pop(self.now_s())
            first_rx = None if frame_set is None else min(
                (self.first_rx[f.stamp] for f in frame_set.frames if f.stamp in self.first_rx), default=None)
            if self.assembler.dropped_stale > dropped:
                self.get_logger().warning(
                    f"dropped a frame set older than {self.assembler.stale_after_s} s (clock {self.now_s():.3f}); "
                    "are the camera stamps on this node's clock (use_sim_time)?",
                    throttle_duration_sec=5.0,
                )
        if frame_set is not None:
            self.process(frame_set, first_rx)

    def process(self, frame_set: FrameSet, first_rx: float | None = None) -> None:
        """Fuse a frame set and publish what it gives; first_rx (perf_counter s): when its first image
        arrived, for the status's assembly_ms."""
        stamp = sec_to_stamp(frame_set.stamp)
        t0 = time.perf_counter()
        assembly_ms = None if first_rx is None else round((t0 - first_rx) * 1e3, 3)
        self.last.update(frame_set_stamp=frame_set.stamp, missing=list(frame_set.missing), assembly_ms=assembly_ms)
        try:
            cloud = fuse(frame_set.frames, self.renderer.workspace, self.voxel_size_m)
        except ValueError as e:
            self.get_logger().error(f"frame set at {frame_set.stamp:.3f} not fused: {e}", throttle_duration_sec=5.0)
            self.publish_status("error", str(e))
            return
        fuse_ms = (time.perf_counter() - t0) * 1e3
        self.cam_points = dict(cloud.per_camera)
        self.last.update(points=len(cloud), fuse_ms=round(fuse_ms, 3))
        if len(cloud) == 0:
            empty = [n for n, k in cloud.per_camera.items() if k == 0]
            message = f"frame set at {frame_set.stamp:.3f}: no point inside the workspace (no return or outside the cube: {', '.join(empty)}); nothing published"
            self.get_logger().warning(message, throttle_duration_sec=5.0)
            self.last.update(render_ms=None, publish_ms=None, views_published=False)
            self.publish_status("empty", message)
            return
        t_publish = time.perf_counter()
        self.pub_points.publish(points_to_cloud(cloud.points, cloud.colors, stamp, BASE_FRAME))
        publish_s = time.perf_counter() - t_publish

        want_views = self.pub_views.get_subscription_count() > 0
        want_rgb = self.pub_rgb.get_subscription_count() > 0
        render_ms = None
        if want_views or want_rgb:
            t0 = time.perf_counter()
            points = torch.from_numpy(cloud.points).to(self.device)
            views = self.renderer.render(points, torch.from_numpy(cloud.colors).to(self.device)).cpu()
            t_publish = time.perf_counter()
            render_ms = round((t_publish - t0) * 1e3, 3)
            if want_views:
                self.pub_views.publish(numpy_to_image(stack_views(views), f"32FC{views.shape[1]}", stamp, BASE_FRAME))
            if want_rgb:
                self.pub_rgb.publish(numpy_to_image(rgb_mosaic(views), "rgb8", stamp, BASE_FRAME))
            publish_s += time.perf_counter() - t_publish
        self.last.update(render_ms=render_ms, publish_ms=round(publish_s * 1e3, 3), views_published=want_views)
        if frame_set.partial:
            self.publish_status("partial", f"fused without {', '.join(frame_set.missing)}")
        else:
            self.publish_status("ok", f"fused {len(frame_set.frames)} camera(s), {len(cloud)} points")


def main(args=None):
    run(FusionNode, args)


if __name__ == "__main__":
    main()
