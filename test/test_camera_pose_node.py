"""camera_pose_node as a real process: a latched static extrinsic, and a wrist pose from FK at the
image stamp that equals the simulated wrist camera's pose (the same hand-eye mount)."""
from __future__ import annotations

import threading

import numpy as np
from conftest import Rec, wait_for
from geometry_msgs.msg import PoseStamped
from scipy.spatial.transform import Rotation
from sensor_msgs.msg import JointState
from test_sim_node import trajectory, wait_subscribed
from trajectory_msgs.msg import JointTrajectory

from rvt_ros.core import franka
from rvt_ros.perception.calibration import save_calibration, sim_calibration, transform_distance
from rvt_ros.ros.common import stamp_to_sec
from rvt_ros.ros.qos import LATCHED, RELIABLE


def pose_matrix(msg: PoseStamped) -> np.ndarray:
    p, q = msg.pose.position, msg.pose.orientation
    T = np.eye(4)
    T[:3, :3] = Rotation.from_quat([q.x, q.y, q.z, q.w]).as_matrix()
    T[:3, 3] = [p.x, p.y, p.z]
    return T


class ByStamp:
    def __init__(self, node, topic):
        self.lock = threading.Lock()
        self.poses: dict[int, PoseStamped] = {}
        node.create_subscription(PoseStamped, topic, self._cb, LATCHED)

    def _cb(self, msg):
        with self.lock:
            self.poses[msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec] = msg

    def snapshot(self) -> dict:
        with self.lock:
            return dict(self.poses)


def test_static_extrinsic_is_published_latched(launch_node, ros_client):
    q = Rotation.from_euler("xyz", [-120, 0, 90], degrees=True).as_quat()
    node = launch_node("camera_pose_node", camera="front", parent="panda_link0", translation="[1.1, 0.05, 0.7]",
                       rotation_xyzw="[" + ",".join(f"{v:.9f}" for v in q) + "]")
    wait_for(lambda: "fixed cameras ['front']" in node.log(), 60, what="camera_pose_node up")
    got = Rec(ros_client, PoseStamped, "/cameras/front/pose", LATCHED)  # subscribed after the publish
    msg = wait_for(got.last, 30, what="the latched pose")
    assert msg.header.frame_id == "panda_link0"
    T = pose_matrix(msg)
    assert np.allclose(T[:3, 3], [1.1, 0.05, 0.7], atol=1e-9)
    assert np.degrees((Rotation.from_matrix(T[:3, :3]).inv() * Rotation.from_quat(q)).magnitude()) < 1e-5
    assert node.alive()


def test_bad_calibration_is_a_clear_error_and_the_node_stays_up(launch_node, tmp_path):
    bad = tmp_path / "calib.yaml"
    bad.write_text("cameras: {front: {parent: world, translation: [1, 2, 3]}}")
    node = launch_node("camera_pose_node", calibration_file=str(bad))
    wait_for(lambda: "no camera poses" in node.log(), 60, what="the error")
    assert "parent 'world'" in node.log() and node.alive()


def test_wrist_pose_is_fk_at_the_image_stamp_like_the_simulated_wrist(launch_node, ros_client, tmp_path):
    calib = tmp_path / "calib.yaml"
    save_calibration(calib, sim_calibration(["front", "wrist"]))
    launch_node("sim_node", use_sim_time=True)
    launch_node("camera_node", use_sim_time=True, cameras="[wrist]", rate_hz=10.0)
    launch_node("camera_pose_node", use_sim_time=True, calibration_file=str(calib), pose_topic="/calib/{name}/pose")
    truth = ByStamp(ros_client, "/cameras/wrist/pose")
    ours = ByStamp(ros_client, "/calib/wrist/pose")
    front = Rec(ros_client, PoseStamped, "/calib/front/pose", LATCHED)
    joints = Rec(ros_client, JointState, "/joint_states")
    wait_for(lambda: set(truth.snapshot()) & set(ours.snapshot()), 90, what="wrist poses from both nodes")
    arm = ros_client.create_publisher(JointTrajectory, "/panda_arm_controller/joint_trajectory", RELIABLE)
    wait_subscribed(arm)
    goal = franka.Q_READY + np.array([0.6, 0.3, -0.3, 0.4, 0.5, -0.4, 0.8])
    t_send = stamp_to_sec(wait_for(joints.last, 30, what="joint states").header.stamp)
    arm.publish(trajectory(franka.ARM_JOINTS, [(3.0, goal)]))
    wait_for(lambda: stamp_to_sec(joints.last().header.stamp) > t_send + 3.5, 120, what="the motion to finish")

    a, b = truth.snapshot(), ours.snapshot()
    common = sorted(set(a) & set(b))
    assert len(common) >= 5, (len(a), len(b), len(common))
    positions = []
    for k in common:
        Ta, Tb = pose_matrix(a[k]), pose_matrix(b[k])
        dt, dr = transform_distance(Ta, Tb)
        assert dt < 1e-4 and dr < 0.05, (k, dt, dr)
        positions.append(Ta[:3, 3])
    # the comparison covered the motion, not one resting pose
    assert np.ptp(np.array(positions), axis=0).max() > 0.1
    # the fixed camera of the same file is latched and equals the sim rig's front camera
    dt, dr = transform_distance(pose_matrix(wait_for(front.last, 10, what="front pose")), sim_calibration(["front"])["front"].matrix)
    assert dt < 1e-6 and dr < 1e-4
