"""fusion_node as a real process, fed synthetic camera topics (analytic scenes) from the test client."""
from __future__ import annotations

import json
import threading
import time

import numpy as np
import torch
from conftest import Rec, wait_for
from fusion_scenes import TABLE, Box, camera_frames
from geometry_msgs.msg import PoseStamped
from scipy.spatial.transform import Rotation
from sensor_msgs.msg import CameraInfo, Image, PointCloud2
from std_msgs.msg import String

from rvt_ros.core.images import decode_image
from rvt_ros.core.workspace import Workspace
from rvt_ros.perception.render import OrthoRenderer, pixel_index, unstack_views
from rvt_ros.ros.common import numpy_to_image, sec_to_stamp, stamp_to_sec
from rvt_ros.ros.nodes.pointcloud import cloud_to_points
from rvt_ros.ros.qos import LATCHED, RELIABLE

RED = Box((0.6, 0.1, 0.025), (0.025, 0.025, 0.025), (230, 20, 20))


class FakeCameras:
    """Publishes the design's camera topics for analytic frames (fusion_scenes.camera_frames)."""

    def __init__(self, node, names):
        self.node = node
        self.pubs = {}
        for n in names:
            base = f"/cameras/{n}"
            self.pubs[n] = (
                node.create_publisher(Image, f"{base}/color/image_raw", RELIABLE),
                node.create_publisher(Image, f"{base}/depth/image_raw", RELIABLE),
                node.create_publisher(CameraInfo, f"{base}/camera_info", LATCHED),
                node.create_publisher(PoseStamped, f"{base}/pose", LATCHED),
            )

    @staticmethod
    def info(f, stamp=None) -> CameraInfo:
        info = CameraInfo()
        info.header.frame_id = f"{f.name}_optical_frame"
        if stamp is not None:
            info.header.stamp = stamp
        info.height, info.width = f.depth.shape
        info.k = [float(v) for v in np.asarray(f.K).reshape(-1)]
        return info

    def calibrate(self, frames):
        for f in frames:
            _, _, info_pub, pose_pub = self.pubs[f.name]
            info_pub.publish(self.info(f))
            pose = PoseStamped()
            pose.header.frame_id = "panda_link0"
            pose.header.stamp = sec_to_stamp(0.0)
            q = Rotation.from_matrix(f.pose[:3, :3]).as_quat()
            pose.pose.position.x, pose.pose.position.y, pose.pose.position.z = (float(v) for v in f.pose[:3, 3])
            pose.pose.orientation.x, pose.pose.orientation.y, pose.pose.orientation.z, pose.pose.orientation.w = (float(v) for v in q)
            pose_pub.publish(pose)

    def publish(self, frames, stamp_s: float):
        """A frame per camera, with its camera_info, as drivers send it (the node reads it volatile)."""
        stamp = sec_to_stamp(stamp_s)
        for f in frames:
            color_pub, depth_pub, info_pub, _ = self.pubs[f.name]
            info_pub.publish(self.info(f, stamp))
            color_pub.publish(numpy_to_image(f.rgb, "rgb8", stamp, f"{f.name}_optical_frame"))
            encoding = "16UC1" if f.depth.dtype == np.uint16 else "32FC1"
            depth_pub.publish(numpy_to_image(f.depth, encoding, stamp, f"{f.name}_optical_frame"))

    def wait_matched(self, timeout=30.0):
        # every topic: camera_info is read volatile, so one sent before its match is lost
        wait_for(lambda: all(pub.get_subscription_count() > 0 for pubs in self.pubs.values() for pub in pubs), timeout, what="fusion_node subscribed")


def now_s(node) -> float:
    return node.get_clock().now().nanoseconds * 1e-9


def status(rec: Rec) -> dict | None:
    m = rec.last()
    return json.loads(m.data) if m else None


def test_views_points_config_from_synthetic_cameras(launch_node, ros_client):
    names = ("front", "wrist")
    node = launch_node("fusion_node", cameras=f"[{','.join(names)}]", image_size=64)
    views_rec = Rec(ros_client, Image, "/rvt/virtual_views")
    rgb_rec = Rec(ros_client, Image, "/rvt/virtual_views/rgb")
    points_rec = Rec(ros_client, PointCloud2, "/rvt/points")
    config_rec = Rec(ros_client, String, "/rvt/virtual_views/config", LATCHED)
    status_rec = Rec(ros_client, String, "/fusion/status", LATCHED)
    cams = FakeCameras(ros_client, names)
    cams.wait_matched()
    frames = camera_frames([TABLE, RED], names=names, size=96)
    frames[1].depth = np.where(np.isfinite(frames[1].depth), np.round(frames[1].depth * 1000), 0).astype(np.uint16)  # wrist: 16UC1 mm
    cams.calibrate(frames)
    wait_for(lambda: views_rec.sub.get_publisher_count() > 0, 20, what="views publisher")
    sent = []

    def delivered():
        sent.append(round(now_s(ros_client), 3))
        cams.publish(frames, sent[-1])
        time.sleep(0.3)
        return views_rec.last() is not None and rgb_rec.last() is not None

    wait_for(delivered, 40, period=0.0, what=f"/rvt/virtual_views (log: {node.log()[-2000:]})")
    msg = views_rec.last()
    assert msg.encoding == "32FC7" and (msg.height, msg.width) == (5 * 64, 64) and msg.header.frame_id == "panda_link0"
    # outputs carry the frame set's stamp: one we sent, the same on /rvt/points
    views_stamp = round(stamp_to_sec(msg.header.stamp), 3)
    assert views_stamp in sent
    assert views_stamp in {round(stamp_to_sec(m.header.stamp), 3) for m in points_rec.msgs}
    views = unstack_views(decode_image(msg))
    config = json.loads(config_rec.last().data)
    r = OrthoRenderer.from_config(config)
    assert r.image_size == 64 and r.workspace == Workspace.sim_table()
    top = torch.tensor([[RED.center[0], RED.center[1], RED.center[2] + RED.half[2]]], dtype=torch.float32)
    uv, _ = r.project(top)
    col, row = pixel_index(uv[0, 0]).tolist()
    assert views[0, 0, row, col] > 0.8 and views[0, 1, row, col] < 0.2  # red, in the top view
    assert np.allclose(views[0, 4:, row, col].numpy(), top[0].numpy(), atol=r.pixel_size_m)
    pts, colors = cloud_to_points(wait_for(points_rec.last, 10, what="/rvt/points"))
    assert len(pts) > 1000 and Workspace.sim_table().contains(pts).all() and colors is not None
    assert decode_image(rgb_rec.last()).shape == (64, 5 * 64, 3)
    st = wait_for(lambda: (s := status(status_rec)) and s["frame_sets"] > 0 and s, 10, what="status")
    assert st["state"] in ("ok", "waiting") and st["cameras"]["wrist"]["state"] == "ok"
    # the last set's wall times: the first of its 4 images here -> complete, fusion, views, publication
    assert 0 <= st["assembly_ms"] < 5000 and st["fuse_ms"] > 0 and st["render_ms"] > 0 and st["publish_ms"] > 0, st
    assert node.alive()


def test_missing_camera_and_nan_depth_are_reported_and_node_survives(launch_node, ros_client):
    names = ("front", "wrist")
    node = launch_node("fusion_node", cameras=f"[{','.join(names)}]", image_size=32, stale_after_s=1.0)
    status_rec = Rec(ros_client, String, "/fusion/status", LATCHED)
    points_rec = Rec(ros_client, PointCloud2, "/rvt/points")
    cams = FakeCameras(ros_client, names)
    cams.wait_matched()
    frames = camera_frames([TABLE, RED], names=names, size=48)
    cams.calibrate(frames)

    # 1. only the front camera sends: the wrist is reported missing, nothing is fused
    def wrist_missing():
        cams.publish(frames[:1], now_s(ros_client))
        time.sleep(0.2)
        s = status(status_rec)
        return s if s and s["state"] == "waiting" and s["cameras"]["wrist"]["state"] == "missing" else None

    s = wait_for(wrist_missing, 20, period=0.0, what="status: wrist missing")
    assert "wrist" in s["message"] and s["frame_sets"] == 0 and not points_rec.msgs

    # 2. both send NaN-only depth: an empty cloud, reported, nothing published
    blank = camera_frames([TABLE, RED], names=names, size=48)
    for f in blank:
        f.depth[:] = np.nan

    def empty_reported():
        cams.publish(blank, now_s(ros_client))
        time.sleep(0.2)
        s = status(status_rec)
        return s if s and s["state"] == "empty" else None

    s = wait_for(empty_reported, 20, period=0.0, what="status: empty")
    assert s["points"] == 0 and "no point" in s["message"] and not points_rec.msgs

    # 3. good frames again: the node is alive and fuses
    def fused():
        cams.publish(frames, now_s(ros_client))
        time.sleep(0.2)
        return points_rec.last()

    wait_for(fused, 20, period=0.0, what="/rvt/points after recovery")
    assert node.alive()


def test_checkpoint_sets_the_renderer_and_a_bad_one_is_a_clear_error(launch_node, ros_client, tmp_path):
    good = tmp_path / "ckpt"
    good.mkdir()
    renderer = OrthoRenderer(Workspace((0.5, 0.0, 0.3), 0.6), image_size=40, splat_radius_px=1)
    (good / "config.json").write_text(json.dumps({"renderer": renderer.to_config(), "cameras": [{"name": "front", "width": 128}]}))
    node = launch_node("fusion_node", checkpoint=str(good))
    config_rec = Rec(ros_client, String, "/rvt/virtual_views/config", LATCHED)
    cfg = wait_for(lambda: config_rec.last(), 30, what="/rvt/virtual_views/config").data
    assert json.loads(cfg) == renderer.to_config()
    # the camera set came from the checkpoint
    wait_for(lambda: ros_client.count_publishers("/cameras/front/depth/image_raw") == 0 and ros_client.count_subscribers("/cameras/front/depth/image_raw") == 1, 10, what="front subscription")
    assert ros_client.count_subscribers("/cameras/wrist/depth/image_raw") == 0
    node.stop()

    bad = tmp_path / "bad"
    bad.mkdir()
    (bad / "config.json").write_text(json.dumps({"renderer": {"image_size": 10}}))
    node = launch_node("fusion_node", checkpoint=str(bad))
    status_rec = Rec(ros_client, String, "/fusion/status", LATCHED)
    s = wait_for(lambda: status(status_rec), 30, what="/fusion/status")
    assert s["state"] == "error" and "renderer config" in s["message"]
    again = wait_for(lambda: (m := status(status_rec)) and m["stamp"] > s["stamp"] and m, 10, what="a repeated /fusion/status")
    assert again["state"] == "error" and again["message"] == s["message"]
    assert node.alive() and "cannot start fusing" in node.log()


def test_views_tool_writes_png_from_the_live_topic(launch_node, ros_client, ros_env, tmp_path):
    import subprocess
    import sys

    import imageio.v3 as iio

    names = ("front",)
    launch_node("fusion_node", cameras="[front]", image_size=48)
    cams = FakeCameras(ros_client, names)
    cams.wait_matched()
    frames = camera_frames([TABLE, RED], names=names, size=64)
    cams.calibrate(frames)
    stop = threading.Event()

    def keep_publishing():  # the views are rendered only while the tool is subscribed
        while not stop.is_set():
            cams.publish(frames, now_s(ros_client))
            time.sleep(0.2)

    publisher = threading.Thread(target=keep_publishing, daemon=True)
    publisher.start()
    out = tmp_path / "live.png"
    try:
        res = subprocess.run([sys.executable, "-m", "rvt_ros.cli", "views", "--out", str(out), "--timeout", "60"], env=ros_env, capture_output=True, text=True, timeout=120)
    finally:
        stop.set()
        publisher.join()
    assert res.returncode == 0, res.stderr
    assert "48 px views" in res.stdout and iio.imread(out).shape[0] > 300
    # nothing on the topic: a clear error, exit code 1
    res = subprocess.run([sys.executable, "-m", "rvt_ros.cli", "views", "--topic", "/nothing", "--timeout", "2", "--out", str(out)], env=ros_env, capture_output=True, text=True, timeout=60)
    assert res.returncode == 1 and "no message on /nothing" in res.stderr
