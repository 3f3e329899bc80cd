"""One image decoder (rvt_ros.core.images) for every reader: each encoding a camera driver may
publish, as an rclpy message and as a rosbags message read back from a bag, gives the same pixels;
and a running fusion_node fed those encodings publishes the cloud the dataset path fuses."""
from __future__ import annotations

import time

import numpy as np
import pytest
from conftest import Rec, wait_for
from fusion_scenes import TABLE, Box, camera_frames
from sensor_msgs.msg import Image, PointCloud2
from test_fusion_node import FakeCameras, now_s

from rvt_ros.core.images import COLOR_ENCODINGS, camera_image, color_image, decode_image, depth_image
from rvt_ros.core.workspace import Workspace
from rvt_ros.data.bag import BagWriter, header, msg, open_reader, typestore
from rvt_ros.perception.fusion import CameraFrame, fuse
from rvt_ros.ros.common import sec_to_stamp
from rvt_ros.ros.nodes.pointcloud import cloud_to_points

RNG = np.random.default_rng(0)
RGB = RNG.integers(0, 256, size=(5, 7, 3), dtype=np.uint8)
GRAY = RNG.integers(0, 256, size=(5, 7), dtype=np.uint8)
DEPTH_M = RNG.uniform(0.2, 2.0, size=(5, 7)).astype(np.float32)
DEPTH_MM = (DEPTH_M * 1000).astype(np.uint16)


def raw_pixels(encoding: str) -> tuple[np.ndarray, np.ndarray]:
    """(the array a driver would put into `encoding`, what the decoder must give back)."""
    alpha = np.full(RGB.shape[:2] + (1,), 255, np.uint8)
    return {
        "rgb8": (RGB, RGB), "bgr8": (RGB[..., ::-1], RGB),
        "rgba8": (np.concatenate([RGB, alpha], 2), RGB), "bgra8": (np.concatenate([RGB[..., ::-1], alpha], 2), RGB),
        "mono8": (GRAY, np.repeat(GRAY[..., None], 3, 2)), "32FC1": (DEPTH_M, DEPTH_M), "16UC1": (DEPTH_MM, DEPTH_MM),
    }[encoding]


def image_fields(array: np.ndarray, encoding: str, big_endian: bool = False, pad: int = 0) -> dict:
    """The sensor_msgs/Image fields of `array` in `encoding`, rows padded by `pad` bytes."""
    a = np.ascontiguousarray(array)
    if big_endian:
        a = a.astype(a.dtype.newbyteorder(">"))
    rows = a.reshape(a.shape[0], -1).view(np.uint8)
    rows = np.concatenate([rows, np.zeros((rows.shape[0], pad), np.uint8)], 1)
    return dict(height=a.shape[0], width=a.shape[1], encoding=encoding, is_bigendian=int(big_endian), step=rows.shape[1],
                data=rows.reshape(-1))


def as_ros(fields: dict, stamp_s: float = 1.0, frame_id: str = "") -> Image:
    m = Image()
    m.header.stamp, m.header.frame_id = sec_to_stamp(stamp_s), frame_id
    m.height, m.width, m.encoding, m.is_bigendian, m.step = (fields[k] for k in ("height", "width", "encoding", "is_bigendian", "step"))
    m.data = fields["data"].tobytes()
    return m


def through_a_bag(path, messages: dict) -> dict:
    """{topic: rosbags Image} written into a bag and read back, as the dataset reads it."""
    with BagWriter(path) as bag:
        for topic in messages:
            bag.add_topic(topic, "sensor_msgs/msg/Image")
        for topic, fields in messages.items():
            m = msg("sensor_msgs/msg/Image", header=header(1_000_000_000, "cam"), **fields)
            bag.write(topic, 1_000_000_000, typestore().serialize_cdr(m, "sensor_msgs/msg/Image"))
    with open_reader(path) as reader:
        return {c.topic: reader.deserialize(raw, c.msgtype) for c, _, raw in reader.messages()}


@pytest.mark.parametrize("encoding", [*COLOR_ENCODINGS, "32FC1", "16UC1"])
def test_every_encoding_decodes_the_same_from_rclpy_and_from_a_bag(encoding, tmp_path):
    sent, want = raw_pixels(encoding)
    cases = {f"/{k}": image_fields(sent, encoding, *v) for k, v in
             {"plain": (False, 0), "padded": (False, 4), "big_endian": (True, 0)}.items() if v[0] is False or sent.itemsize > 1}
    from_bag = through_a_bag(tmp_path / "bag", cases)
    kind = "color" if encoding in COLOR_ENCODINGS else "depth"
    for topic, fields in cases.items():
        for m in (as_ros(fields), from_bag[topic]):
            got = camera_image(m, kind)
            assert got.dtype == want.dtype and got.shape == want.shape and np.array_equal(got, want), (topic, type(m))


def test_wrong_kinds_and_short_data_are_clear_errors():
    with pytest.raises(ValueError, match="colour image encoding '32FC1' not supported"):
        color_image(as_ros(image_fields(DEPTH_M, "32FC1")))
    with pytest.raises(ValueError, match="depth image encoding 'rgb8' not supported"):
        depth_image(as_ros(image_fields(RGB, "rgb8")))
    with pytest.raises(ValueError, match="unsupported image encoding 'yuv422'"):
        decode_image(_with(as_ros(image_fields(RGB, "rgb8")), encoding="yuv422"))
    short = as_ros(image_fields(RGB, "rgb8"))
    short.data = short.data[:-1]
    with pytest.raises(ValueError, match="too short"):
        color_image(short)
    views = np.arange(2 * 3 * 7, dtype=np.float32).reshape(2, 3, 7)
    assert np.array_equal(decode_image(as_ros(image_fields(views, "32FC7"))), views)  # the stacked virtual views


def _with(m: Image, **fields) -> Image:
    for k, v in fields.items():
        setattr(m, k, v)
    return m


# One camera per colour encoding, depth in metres and millimetres: what a mixed real rig sends.
ENCODINGS = {"front": ("bgr8", "32FC1"), "left_shoulder": ("rgba8", "16UC1"), "right_shoulder": ("bgra8", "32FC1"),
             "wrist": ("mono8", "16UC1")}


def test_fusion_node_fuses_every_encoding_as_the_dataset_path_does(launch_node, ros_client, tmp_path):
    names = tuple(ENCODINGS)
    frames = camera_frames([TABLE, Box((0.6, 0.1, 0.025), (0.025, 0.025, 0.025), (230, 20, 20))], names=names, size=48)
    for f in frames:
        if ENCODINGS[f.name][1] == "16UC1":
            f.depth = np.where(np.isfinite(f.depth), np.round(f.depth * 1000), 0).astype(np.uint16)
        if ENCODINGS[f.name][0] == "mono8":
            f.rgb = np.repeat(f.rgb.mean(-1).astype(np.uint8)[..., None], 3, 2)
    fields = {}
    for f in frames:
        color, depth = ENCODINGS[f.name]
        fields[f"/cameras/{f.name}/color/image_raw"] = image_fields(_driver_array(f.rgb, color), color)
        fields[f"/cameras/{f.name}/depth/image_raw"] = image_fields(f.depth, depth)
    # the dataset path: the messages from a bag, decoded by the dataset's call, fused
    read = through_a_bag(tmp_path / "bag", fields)
    decoded = [CameraFrame(f.name, f.stamp, camera_image(read[f"/cameras/{f.name}/color/image_raw"], "color"),
                           camera_image(read[f"/cameras/{f.name}/depth/image_raw"], "depth"), f.K, f.pose) for f in frames]
    expected = fuse(decoded, Workspace.sim_table())
    assert len(expected) > 1000 and all(n > 0 for n in expected.per_camera.values())
    # the same messages through a running fusion_node
    node = launch_node("fusion_node", cameras=f"[{','.join(names)}]", image_size=32)
    points_rec = Rec(ros_client, PointCloud2, "/rvt/points")
    cams = FakeCameras(ros_client, names)
    cams.wait_matched()
    cams.calibrate(frames)

    def delivered():
        stamp = round(now_s(ros_client), 3)
        for f in frames:
            color_pub, depth_pub, _, _ = cams.pubs[f.name]
            color_pub.publish(as_ros(fields[f"/cameras/{f.name}/color/image_raw"], stamp, f"{f.name}_optical_frame"))
            depth_pub.publish(as_ros(fields[f"/cameras/{f.name}/depth/image_raw"], stamp, f"{f.name}_optical_frame"))
        time.sleep(0.5)
        return points_rec.last()

    cloud = wait_for(delivered, 40, period=0.0, what=f"/rvt/points (log: {node.log()[-2000:]})")
    points, colors = cloud_to_points(cloud)
    order_a, order_b = np.lexsort(points.T), np.lexsort(expected.points.T)
    assert points.shape == expected.points.shape
    assert np.array_equal(points[order_a], expected.points[order_b].astype(np.float32))
    assert np.allclose(colors[order_a], expected.colors[order_b], atol=1 / 255)
    assert node.alive()


def _driver_array(rgb: np.ndarray, encoding: str) -> np.ndarray:
    """An RGB image as a driver publishing `encoding` lays it out."""
    alpha = np.full(rgb.shape[:2] + (1,), 255, np.uint8)
    return {"rgb8": rgb, "bgr8": rgb[..., ::-1], "rgba8": np.concatenate([rgb, alpha], 2),
            "bgra8": np.concatenate([rgb[..., ::-1], alpha], 2), "mono8": rgb[..., 0]}[encoding]
