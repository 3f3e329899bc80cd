"""The real-robot path through real processes, with the sim standing in for the hardware:
- a camera stream as a real RGB-D driver sends it (16UC1 mm depth, depth stamped later than colour,
  camera_info volatile with every frame) plus camera_pose_node's static extrinsic fuses through
  fusion_node;
- executor dry_run end to end: actions are planned and the path published, nothing moves; the
  episode ends on /rvt/stop."""
from __future__ import annotations

import json
import threading

import numpy as np
import pytest
from conftest import Rec, wait_for
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
from sensor_msgs.msg import CameraInfo, Image, JointState, PointCloud2
from std_msgs.msg import String
from std_srvs.srv import Trigger
from trajectory_msgs.msg import JointTrajectory
from visualization_msgs.msg import Marker

from rvt_ros.core import franka, schemas
from rvt_ros.core.images import decode_image
from rvt_ros.core.transforms import matrix_pose
from rvt_ros.perception import Workspace, depth_to_points
from rvt_ros.perception.calibration import sim_calibration
from rvt_ros.ros.common import numpy_to_image, sec_to_stamp, stamp_to_sec
from rvt_ros.ros.nodes.pointcloud import cloud_to_points
from rvt_ros.ros.qos import LATCHED, RELIABLE, RELIABLE_SHALLOW

STARTUP_S = 120.0
HISTORY = QoSProfile(depth=200, reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.TRANSIENT_LOCAL)
JITTER_S = 0.013  # the depth image is stamped this much after its colour image



class RealDriver:
    """Re-publishes the sim's front camera as a real driver would, under camera name `name`:
    rgb8 colour at the frame stamp, 16UC1 millimetre depth (0 = no return) stamped JITTER_S later,
    camera_info with every colour image."""

    def __init__(self, node, name="realcam", source="front"):
        base = f"/cameras/{name}"
        self.color = node.create_publisher(Image, f"{base}/color/image_raw", RELIABLE_SHALLOW)
        self.depth = node.create_publisher(Image, f"{base}/depth/image_raw", RELIABLE_SHALLOW)
        self.info = node.create_publisher(CameraInfo, f"{base}/camera_info", RELIABLE)  # volatile, like most drivers
        self.lock = threading.Lock()
        self.K = None
        self.sent_color: list[float] = []
        self.depth_m: dict[float, np.ndarray] = {}
        node.create_subscription(CameraInfo, f"/cameras/{source}/camera_info", self._on_info, LATCHED)
        node.create_subscription(Image, f"/cameras/{source}/color/image_raw", self._on_color, RELIABLE_SHALLOW)
        node.create_subscription(Image, f"/cameras/{source}/depth/image_raw", self._on_depth, RELIABLE_SHALLOW)

    def _on_info(self, msg):
        self.K = msg

    def _on_color(self, msg):
        if self.K is None:
            return
        info = CameraInfo()
        info.header = msg.header
        info.height, info.width, info.k, info.d, info.distortion_model = self.K.height, self.K.width, self.K.k, self.K.d, self.K.distortion_model
        self.info.publish(info)
        msg.header.frame_id = "realcam_optical_frame"
        self.color.publish(msg)
        with self.lock:
            self.sent_color.append(stamp_to_sec(msg.header.stamp))

    def _on_depth(self, msg):
        depth = decode_image(msg)
        mm = np.where(np.isfinite(depth), np.round(depth * 1000.0), 0).astype(np.uint16)
        stamp = stamp_to_sec(msg.header.stamp)
        with self.lock:
            self.depth_m[round(stamp, 6)] = depth
        self.depth.publish(numpy_to_image(mm, "16UC1", sec_to_stamp(stamp + JITTER_S), "realcam_optical_frame"))


def test_16uc1_depth_with_unequal_stamps_and_a_static_extrinsic_fuses(launch_node, ros_client):
    t, q = matrix_pose(sim_calibration(["front"])["front"].matrix)
    launch_node("sim_node", use_sim_time=False)
    launch_node("camera_node", use_sim_time=True, cameras="[front]", rate_hz=5.0)
    launch_node("camera_pose_node", use_sim_time=True, camera="realcam", parent="panda_link0",
                translation="[" + ",".join(f"{v:.9f}" for v in t) + "]", rotation_xyzw="[" + ",".join(f"{v:.9f}" for v in q) + "]")
    fusion = launch_node("fusion_node", use_sim_time=True, cameras="[realcam]", slop_s=0.03, image_size=64)
    driver = RealDriver(ros_client)
    points = Rec(ros_client, PointCloud2, "/rvt/points", RELIABLE_SHALLOW)
    status = Rec(ros_client, String, "/fusion/status", HISTORY, lambda m: json.loads(m.data))
    wait_for(lambda: len(points.all()) >= 3, STARTUP_S, what="fused clouds from the 16UC1 stream")
    cloud = points.all()[-1]
    stamp = stamp_to_sec(cloud.header.stamp)
    # the frame set is stamped with its oldest image: the colour image, not the later depth
    with driver.lock:
        assert any(abs(stamp - s) < 1e-6 for s in driver.sent_color), (stamp, driver.sent_color[-3:])
        depth_m = driver.depth_m[round(stamp, 6)]
    xyz, _ = cloud_to_points(cloud)
    assert len(xyz) > 1000 and np.all(np.isfinite(xyz))
    # millimetre depth through the sim front camera's extrinsic: the table top (z = 0) comes out flat
    table = np.abs(xyz[:, 2]) < 0.01
    assert table.mean() > 0.3 and np.abs(xyz[table, 2]).mean() < 0.004
    # the same points as the metric depth gives through the same intrinsics and extrinsic, to the
    # millimetre rounding
    K = np.asarray(driver.K.k, dtype=float).reshape(3, 3)
    ref = depth_to_points(depth_m, K, sim_calibration(["front"])["front"].matrix).reshape(-1, 3)
    ref = ref[np.all(np.isfinite(ref), axis=1)]
    ref = ref[Workspace.sim_table().contains(ref)]
    assert abs(len(xyz) - len(ref)) <= 0.01 * len(ref), (len(xyz), len(ref))
    assert np.abs(np.median(xyz, axis=0) - np.median(ref, axis=0)).max() < 0.002
    ok = [s for s in status.all() if s["state"] == "ok"]
    assert ok and "realcam" in ok[-1]["cameras"], status.all()[-3:]
    assert fusion.alive()


@pytest.mark.slow
def test_dry_run_end_to_end_plans_publishes_and_nothing_moves(launch_node, ros_client):
    launch_node("sim_node", task="stack_blocks", variation=0, seed=1)  # many keyframes: /rvt/stop comes mid-episode
    launch_node("camera_node", use_sim_time=True, cameras="[front]", width=64, height=64, rate_hz=5.0)
    ex = launch_node("executor_node", use_sim_time=True, backend="ros2_control", dry_run=True)
    expert = launch_node("expert_node", use_sim_time=True, camera="front")
    status = Rec(ros_client, String, "/rvt/status", HISTORY, lambda m: schemas.parse("policy_status", m.data))
    actions = Rec(ros_client, String, "/rvt/action", RELIABLE, lambda m: schemas.parse("keyframe_action", m.data))
    execs = Rec(ros_client, String, "/executor/status", HISTORY, lambda m: schemas.parse("executor_status", m.data))
    episodes = Rec(ros_client, String, "/sim/episode", LATCHED, lambda m: schemas.parse("sim_episode", m.data))
    paths = Rec(ros_client, Marker, "/executor/planned_path", RELIABLE)
    arm = Rec(ros_client, JointTrajectory, "/panda_arm_controller/joint_trajectory", RELIABLE)
    hand = Rec(ros_client, JointTrajectory, "/panda_hand_controller/joint_trajectory", RELIABLE)
    joints = Rec(ros_client, JointState, "/joint_states", RELIABLE)
    # the expert idle with the episode (episode_start_stamp set): before it, a command is rejected
    wait_for(lambda: episodes.all() and any(s["state"] == "idle" and s["episode_start_stamp"] is not None for s in status.all())
             and any("ready" in e["reason"] for e in execs.all()), STARTUP_S, what="the graph up")
    d0 = dict(zip(joints.all()[-1].name, joints.all()[-1].position))
    q0 = np.array([d0[j] for j in franka.ARM_JOINTS])
    pub = ros_client.create_publisher(String, "/rvt/command", RELIABLE)
    wait_for(lambda: pub.get_subscription_count() > 0, 30, what="expert subscribed")
    pub.publish(String(data=episodes.all()[-1]["description"]))

    def dry_done():
        return [e for e in execs.all() if e["state"] == "succeeded" and e.get("dry_run")]

    try:
        wait_for(lambda: len(dry_done()) >= 2, 240, what="two dry-run actions planned")
    except BaseException:
        print("EXPERT LOG\n", expert.log()[-3000:], "\nEXECUTOR LOG\n", ex.log()[-3000:], "\nSTATUS", status.all()[-3:], "\nEXEC", execs.all()[-3:])
        raise
    stop = ros_client.create_client(Trigger, "/rvt/stop")
    assert stop.wait_for_service(timeout_sec=30)
    answer = stop.call(Trigger.Request(), timeout_sec=30)
    assert answer is not None and answer.success
    wait_for(lambda: any(s["state"] in ("stopped", "succeeded", "failed") for s in status.all()), 60, what="the episode's end")
    final = [s for s in status.all() if s["state"] in ("stopped", "succeeded", "failed")][-1]
    if answer.message == "nothing to stop":  # dry runs are instant: the expert may have run out of keyframes first
        assert final["state"] == "failed" and "keyframes are done" in final["reason"], final
    else:
        assert final["state"] == "stopped" and "/rvt/stop" in final["reason"], final
    # planned and published ...
    assert len(actions.all()) >= 2 and all("dry run" in e["reason"] for e in dry_done())
    assert paths.all() and max(len(m.points) for m in paths.all()) > 10
    # ... and nothing moved: no trajectory went out, the arm is where it was
    assert arm.all() == [] and hand.all() == []
    d1 = dict(zip(joints.all()[-1].name, joints.all()[-1].position))
    assert np.abs(np.array([d1[j] for j in franka.ARM_JOINTS]) - q0).max() < 1e-3


@pytest.mark.parametrize("name", ["real_single_camera", "real_panda", "sim_demo"])
def test_shipped_profiles_name_real_nodes_and_real_ones_start_in_dry_run(name):
    from rvt_ros.ros.launcher import Launcher

    launch = Launcher(name, output="log")  # checks every node's module exists; starts nothing
    nodes = {n.name: n for n in launch.profile.nodes}
    assert {"fusion_node", "policy_node", "executor_node"} <= set(nodes)
    assert nodes["policy_node"].respawn and nodes["policy_node"].parameters["allow_untrained"] is False
    if name.startswith("real"):
        assert "sim_node" not in nodes and "camera_node" not in nodes and launch.profile.use_sim_time is False
        ex = nodes["executor_node"].parameters
        assert ex["dry_run"] is True and ex["backend"] == "ros2_control"
        assert nodes["policy_node"].parameters["capture_service"] == "none"
        assert "camera_pose_node" in nodes
