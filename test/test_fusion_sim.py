"""sim_node + camera_node + fusion_node as real processes: the virtual views' XYZ channels agree with
the sim's true block positions (/sim/object_poses) at the views' stamp."""
from __future__ import annotations

import json
import threading

import numpy as np
import pytest
import torch
from conftest import wait_for
from geometry_msgs.msg import PoseArray
from rclpy.qos import QoSProfile, ReliabilityPolicy
from scipy.spatial.transform import Rotation
from sensor_msgs.msg import Image
from std_msgs.msg import String

from rvt_ros.core.images import decode_image
from rvt_ros.perception.render import OrthoRenderer, pixel_index, unstack_views
from rvt_ros.ros.common import stamp_to_sec
from rvt_ros.ros.qos import LATCHED, RELIABLE_SHALLOW

TOLERANCE_M = 0.005


class Poses:
    """/sim/object_poses keyed by stamp (ns), the last few hundred."""

    def __init__(self, node):
        self.lock = threading.Lock()
        self.by_stamp: dict[int, PoseArray] = {}
        self.first_key: int | None = None  # poses from before the subscription matched never arrive
        # 120 Hz: a deep queue, so the pose message of the views' stamp is never overwritten unread
        node.create_subscription(PoseArray, "/sim/object_poses", self._cb, QoSProfile(depth=2000, reliability=ReliabilityPolicy.RELIABLE))

    def _cb(self, msg):
        key = msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec
        with self.lock:
            self.by_stamp[key] = msg
            if self.first_key is None:
                self.first_key = key
            if len(self.by_stamp) > 600:
                del self.by_stamp[min(self.by_stamp)]

    def at(self, key):
        with self.lock:
            return self.by_stamp.get(key)


def block_tops(episode: dict, poses: PoseArray) -> dict[str, np.ndarray]:
    """Name -> world position of the centre of each upright block's top face."""
    tops = {}
    for body, pose in zip(episode["bodies"], poses.poses):
        if body["kind"] != "block":
            continue
        R = Rotation.from_quat([pose.orientation.x, pose.orientation.y, pose.orientation.z, pose.orientation.w]).as_matrix()
        if R[2, 2] < 0.99:  # tipped over: its top face is not the +z face
            continue
        tops[body["name"]] = np.array([pose.position.x, pose.position.y, pose.position.z]) + R[:, 2] * body["size_m"][2] / 2
    return tops


@pytest.mark.slow
@pytest.mark.ci
def test_virtual_views_xyz_match_true_block_positions(launch_node, ros_client):
    launch_node("sim_node", use_sim_time=True)
    launch_node("camera_node", use_sim_time=True)
    fusion = launch_node("fusion_node", use_sim_time=True)
    episode_msgs, views_msgs, config_msgs = [], [], []
    ros_client.create_subscription(String, "/sim/episode", episode_msgs.append, LATCHED)
    ros_client.create_subscription(String, "/rvt/virtual_views/config", config_msgs.append, LATCHED)
    ros_client.create_subscription(Image, "/rvt/virtual_views", views_msgs.append, RELIABLE_SHALLOW)
    poses = Poses(ros_client)

    wait_for(lambda: len(views_msgs) >= 2, 120, what=f"two /rvt/virtual_views (fusion log: {fusion.log()[-1500:]})")
    episode = json.loads(wait_for(lambda: episode_msgs and episode_msgs[-1], 10, what="/sim/episode").data)
    r = OrthoRenderer.from_config(json.loads(wait_for(lambda: config_msgs and config_msgs[-1], 10, what="config").data))
    assert r.image_size == 220

    def stamp_ns(m):
        return m.header.stamp.sec * 1_000_000_000 + m.header.stamp.nanosec

    # views of a frame taken after the pose subscription matched, so its pose message can be here
    msg = wait_for(lambda: poses.first_key is not None and next((m for m in reversed(views_msgs) if stamp_ns(m) >= poses.first_key), None),
                   60, what="/rvt/virtual_views stamped after the first /sim/object_poses")
    key = stamp_ns(msg)
    truth = wait_for(lambda: poses.at(key), 10, what=f"/sim/object_poses at the views' stamp {stamp_to_sec(msg.header.stamp):.3f}")
    views = unstack_views(decode_image(msg))
    tops = block_tops(episode, truth)
    assert len(tops) >= 4

    checked, errors = 0, {}
    for name, top in tops.items():
        uv, _ = r.project(torch.tensor(top[None], dtype=torch.float32))
        col, row = pixel_index(uv[0, 0]).tolist()  # the top view looks down on the block's top face
        pixel = views[0, :, row, col]
        if pixel[3] < 0 or pixel[6] > top[2] + 0.02:  # empty, or under the arm (something above it)
            continue
        checked += 1
        errors[name] = float(np.abs(pixel[4:].numpy() - top).max())
    print("block top errors (m):", errors)
    assert checked >= len(tops) // 2, f"only {checked} of {len(tops)} blocks visible from above"
    assert max(errors.values()) <= TOLERANCE_M, errors
