"""camera_node with sim_node, as real processes: frame sets, geometry, the riding wrist camera, capture."""
from __future__ import annotations

import threading

import numpy as np
from conftest import Rec, wait_for
from geometry_msgs.msg import PoseArray, PoseStamped
from scipy.spatial.transform import Rotation
from sensor_msgs.msg import CameraInfo, Image, JointState
from std_msgs.msg import String
from std_srvs.srv import Trigger
from test_sim_node import trajectory, wait_subscribed
from trajectory_msgs.msg import JointTrajectory

from rvt_ros.core import franka, schemas, topics
from rvt_ros.core.images import decode_image
from rvt_ros.perception import depth_to_points
from rvt_ros.ros.common import stamp_to_sec
from rvt_ros.ros.nodes.camera_node import CAPTURE_WAIT_S
from rvt_ros.ros.qos import LATCHED, RELIABLE, RELIABLE_SHALLOW, latched, reliable
from rvt_ros.sim.camera import CAMERA_NAMES, DEFAULT_CAMERAS

BLOCK_M = 0.05


class Frames:
    """Every camera topic of `names`, keyed by stamp (ns)."""

    def __init__(self, node, names):
        self.lock = threading.Lock()
        self.by_stamp: dict[int, dict] = {}
        self.info: dict[str, CameraInfo] = {}
        for n in names:
            base = f"/cameras/{n}"
            node.create_subscription(Image, f"{base}/color/image_raw", lambda m, n=n: self._put(n, "rgb", m), RELIABLE_SHALLOW)
            node.create_subscription(Image, f"{base}/depth/image_raw", lambda m, n=n: self._put(n, "depth", m), RELIABLE_SHALLOW)
            node.create_subscription(PoseStamped, f"{base}/pose", lambda m, n=n: self._put(n, "pose", m), LATCHED)
            node.create_subscription(CameraInfo, f"{base}/camera_info", lambda m, n=n: self._info(n, m), LATCHED)
        self.names = list(names)

    def _put(self, name, kind, msg):
        key = msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec
        with self.lock:
            self.by_stamp.setdefault(key, {}).setdefault(name, {})[kind] = msg

    def _info(self, name, msg):
        with self.lock:
            self.info[name] = msg

    def complete(self) -> list[int]:
        """Stamps for which every camera delivered rgb, depth and pose."""
        with self.lock:
            return sorted(
                k for k, cams in self.by_stamp.items()
                if all(len(cams.get(n, {})) == 3 for n in self.names) and len(self.info) == len(self.names)
            )

    def get(self, key):
        with self.lock:
            return self.by_stamp[key]


def pose_matrix(msg: PoseStamped) -> np.ndarray:
    p, q = msg.pose.position, msg.pose.orientation
    T = np.eye(4)
    T[:3, :3] = Rotation.from_quat([q.x, q.y, q.z, q.w]).as_matrix()
    T[:3, 3] = [p.x, p.y, p.z]
    return T


def start_graph(launch_node, ros_client, cameras=CAMERA_NAMES, **camera_params):
    sim = launch_node("sim_node", use_sim_time=True)
    cam = launch_node("camera_node", use_sim_time=True, cameras="[" + ",".join(cameras) + "]", **camera_params)
    return sim, cam


def test_four_cameras_deliver_matching_frame_sets_with_exact_geometry(launch_node, ros_client):
    sim, cam = start_graph(launch_node, ros_client)
    frames = Frames(ros_client, CAMERA_NAMES)
    poses = Rec(ros_client, PoseArray, "/sim/object_poses")
    wait_for(lambda: len(frames.complete()) >= 2, 90, what="two complete frame sets from all four cameras")
    stamps = frames.complete()
    assert stamps[-1] > stamps[0]
    key = stamps[-1]
    fs = frames.get(key)
    wait_for(lambda: poses.last() is not None, 10, what="object poses")
    blocks = [(np.array([p.position.x, p.position.y, p.position.z]),
               Rotation.from_quat([p.orientation.x, p.orientation.y, p.orientation.z, p.orientation.w]))
              for p in poses.last().poses[1:]]  # body 0 is the platform
    platform = poses.last().poses[0].position

    top_points = 0
    for name in CAMERA_NAMES:
        rgb = decode_image(fs[name]["rgb"])
        depth = decode_image(fs[name]["depth"])
        assert fs[name]["rgb"].encoding == "rgb8" and fs[name]["depth"].encoding == "32FC1"
        assert rgb.shape == (128, 128, 3) and depth.shape == (128, 128)
        info = frames.info[name]
        K = np.array(info.k).reshape(3, 3)
        assert info.width == 128 and info.height == 128
        assert K[0, 2] == 64.0 and K[1, 2] == 63.0, "K carries TinyRenderer's pixel offset"
        pts = depth_to_points(depth, K, pose_matrix(fs[name]["pose"]))
        valid = ~np.isnan(pts[..., 2])
        assert valid.sum() > 0.5 * valid.size

        # Table top: points near z = 0, away from the props, the robot base and the table's edges.
        p = pts[valid]
        keep = np.abs(p[:, 2]) < 0.02
        keep &= np.hypot(p[:, 0], p[:, 1]) > 0.2
        keep &= (p[:, 0] > -0.35) & (p[:, 0] < 0.95) & (np.abs(p[:, 1]) < 0.85)
        for c, _ in blocks:
            keep &= np.hypot(p[:, 0] - c[0], p[:, 1] - c[1]) > 0.045
        keep &= np.hypot(p[:, 0] - platform.x, p[:, 1] - platform.y) > 0.095
        table = p[keep]
        assert len(table) > 1500, f"{name} sees the table"
        assert np.abs(table[:, 2]).max() < 1e-3, f"{name}: table top off by {np.abs(table[:, 2]).max() * 1e3:.2f} mm"

        # Block top faces: points over a block's footprint (shrunk 5 mm), above mid-height.
        colors = rgb[valid]
        for k, (c, rot) in enumerate(blocks):
            local = rot.inv().apply(p - c)
            on_top = (np.abs(local[:, 0]) < BLOCK_M / 2 - 0.005) & (np.abs(local[:, 1]) < BLOCK_M / 2 - 0.005)
            on_top &= p[:, 2] > 0.03
            if on_top.any():
                err = np.abs(p[on_top, 2] - BLOCK_M).max()
                assert err < 2e-3, f"{name}: block{k} top face off by {err * 1e3:.2f} mm"
                top_points += int(on_top.sum())
                if k < 4:  # the four target blocks are red in variation 0
                    red = colors[on_top].astype(int)
                    assert np.all(red[:, 0] > red[:, 1] + 40), f"{name}: block{k} top is red"
    assert top_points > 50, "the cameras see block tops"
    assert sim.alive() and cam.alive()


def test_wrist_camera_pose_is_forward_kinematics_at_the_frame_stamp(launch_node, ros_client):
    import pinocchio as pin

    sim, cam = start_graph(launch_node, ros_client, cameras=["wrist"], rate_hz=10.0)
    joints = Rec(ros_client, JointState, "/joint_states")
    frames = Frames(ros_client, ["wrist"])
    wait_for(lambda: len(frames.complete()) >= 1 and joints.last() is not None, 90, what="wrist frames")
    arm = ros_client.create_publisher(JointTrajectory, "/panda_arm_controller/joint_trajectory", RELIABLE)
    wait_subscribed(arm)
    goal = franka.Q_READY + np.array([0.6, 0.3, -0.3, 0.4, 0.5, -0.4, 0.8])
    t_send = stamp_to_sec(joints.last().header.stamp)
    arm.publish(trajectory(franka.ARM_JOINTS, [(3.0, goal)]))
    wait_for(lambda: stamp_to_sec(joints.last().header.stamp) > t_send + 3.2, 90, what="the motion to finish")

    model = pin.buildModelFromUrdf(str(franka.urdf_path()))
    data = model.createData()
    hand = model.getFrameId(franka.HAND_FRAME)
    mount = DEFAULT_CAMERAS["wrist"].mount_matrix()
    q_by_stamp = {}
    for m in joints.all():
        d = dict(zip(m.name, m.position))
        q_by_stamp[m.header.stamp.sec * 1_000_000_000 + m.header.stamp.nanosec] = (
            np.array([d[n] for n in franka.ARM_JOINTS]), np.array(m.velocity[:7]))
    moving = 0
    positions = []
    for key in frames.complete():
        if key not in q_by_stamp:
            continue
        q, dq = q_by_stamp[key]
        qq = np.zeros(model.nq)
        qq[:7] = q
        pin.framesForwardKinematics(model, data, qq)
        fk = data.oMf[hand].homogeneous @ mount
        T = pose_matrix(frames.get(key)["wrist"]["pose"])
        assert np.abs(T[:3, 3] - fk[:3, 3]).max() < 1e-4
        assert np.abs(T[:3, :3] - fk[:3, :3]).max() < 1e-4
        if np.abs(dq).max() > 0.05:
            moving += 1
            positions.append(T[:3, 3])
    assert moving >= 5, f"only {moving} wrist frames while the arm moved"
    assert np.ptp(np.array(positions), axis=0).max() > 0.05, "the wrist camera rides on the moving hand"
    assert sim.alive() and cam.alive()


def test_capture_service_with_one_camera(launch_node, ros_client):
    sim, cam = start_graph(launch_node, ros_client, cameras=["front"], rate_hz=0.0)
    frames = Frames(ros_client, ["front"])
    reports = Rec(ros_client, String, topics.CAMERA_STATUS, latched(10), parse=lambda m: schemas.parse("camera_status", m.data))
    capture = ros_client.create_client(Trigger, "/cameras/capture")
    assert capture.wait_for_service(timeout_sec=60)

    def call():
        fut = capture.call_async(Trigger.Request())
        wait_for(fut.done, 30, what="/cameras/capture")
        return fut.result()

    def frame_set_after(asked_s):
        """The stamp (ns) of a complete frame set from at least asked_s, or None."""
        later = [k for k in frames.complete() if k >= int(round(asked_s * 1e9))]
        return min(later) if later else None

    # the answer comes at once, with the sim time asked from; the frame set follows on the topics
    res = wait_for(lambda: (r := call()).success and r, 60, what="a successful capture")
    t = float(res.message)
    key = wait_for(lambda: frame_set_after(t), 30, what="the captured frame set")
    res2 = wait_for(lambda: (r := call()).success and float(r.message) > key * 1e-9 and r, 30, what="a capture asked after the first frame set")
    key2 = wait_for(lambda: frame_set_after(float(res2.message)), 30, what="the second captured frame set")
    assert key2 > key
    # each frame set's /cameras/status: its stamp, asked for, and where its wall time went
    both = wait_for(lambda: len(r := {round(m["frame_set_stamp"] * 1e9): m for m in reports.all()}) >= 2 and r, 30, what="/cameras/status")
    for k in (key, key2):
        report = both[k]
        assert report["cameras"] == ["front"] and report["trigger"] == "capture", report
        assert report["render_ms"] > 0 and report["publish_ms"] > 0 and 0 <= report["state_wait_ms"] < 1e3 * CAPTURE_WAIT_S + 500, report
    assert both[key2]["frame_sets"] == both[key]["frame_sets"] + 1
    info = frames.info["front"]
    assert np.allclose(np.array(info.k).reshape(3, 3), DEFAULT_CAMERAS["front"].intrinsics())
    assert ros_client.count_publishers("/cameras/wrist/color/image_raw") == 0
    assert sim.alive() and cam.alive()


def test_mirror_follows_a_sim_reset(launch_node, ros_client):
    """After /sim/reset with a new seed, the camera's blocks stand where the sim's new poses say."""
    from rcl_interfaces.msg import Parameter, ParameterType, ParameterValue
    from rcl_interfaces.srv import SetParameters

    sim, cam = start_graph(launch_node, ros_client, cameras=["front"], rate_hz=10.0)
    frames = Frames(ros_client, ["front"])
    # 120 Hz: a deep queue, so the pose message of the frame's stamp is never overwritten unread
    poses = Rec(ros_client, PoseArray, "/sim/object_poses", reliable(2000))
    wait_for(lambda: len(frames.complete()) >= 1, 90, what="front frames")
    setp = ros_client.create_client(SetParameters, "/sim_node/set_parameters")
    reset = ros_client.create_client(Trigger, "/sim/reset")
    assert setp.wait_for_service(timeout_sec=20) and reset.wait_for_service(timeout_sec=20)
    req = SetParameters.Request()
    req.parameters = [Parameter(name="seed", value=ParameterValue(type=ParameterType.PARAMETER_INTEGER, integer_value=3))]
    fut = setp.call_async(req)
    wait_for(fut.done, 20, what="set_parameters")
    fut = reset.call_async(Trigger.Request())
    wait_for(fut.done, 30, what="/sim/reset")
    assert fut.result().success
    t_reset = stamp_to_sec(poses.last().header.stamp)
    key = wait_for(lambda: next((k for k in frames.complete() if k * 1e-9 > t_reset + 0.5), None), 60,
                   what="a frame set after the reset")
    at_key = wait_for(lambda: next((m for m in poses.all() if m.header.stamp.sec * 1_000_000_000 + m.header.stamp.nanosec == key), None),
                      10, what="the poses of the frame's stamp")
    blocks = [np.array([p.position.x, p.position.y]) for p in at_key.poses[1:]]
    fs = frames.get(key)["front"]
    K = np.array(frames.info["front"].k).reshape(3, 3)
    p = depth_to_points(decode_image(fs["depth"]), K, pose_matrix(fs["pose"])).reshape(-1, 3)
    tops = p[(np.abs(p[:, 2] - BLOCK_M) < 2e-3) & (np.hypot(p[:, 0], p[:, 1]) > 0.2)]  # not the robot base
    assert len(tops) > 20
    # Every block-top point lies on one of the new blocks.
    d = np.min([np.hypot(tops[:, 0] - b[0], tops[:, 1] - b[1]) for b in blocks], axis=0)
    assert np.all(d < 0.04), "the mirror shows the new layout"
    assert cam.alive()


def test_unknown_camera_names_are_dropped_with_an_error(launch_node, ros_client):
    sim, cam = start_graph(launch_node, ros_client, cameras=["wrist", "ceiling"], rate_hz=5.0)
    frames = Frames(ros_client, ["wrist"])
    wait_for(lambda: len(frames.complete()) >= 1, 90, what="wrist frames")
    assert "unknown cameras ['ceiling']" in cam.log()
    assert ros_client.count_publishers("/cameras/ceiling/color/image_raw") == 0
    assert cam.alive()


def test_state_messages_are_paired_by_the_stamp_read_from_their_serialized_bytes():
    """SimStateListener takes the 120 Hz state topics serialized and reads only their stamps; a
    state is decoded when asked for."""
    from rclpy.serialization import serialize_message

    from rvt_ros.ros.common import sec_to_stamp
    from rvt_ros.ros.nodes.sim_state import serialized_stamp_ns

    for seconds in (0.0, 1.5, 1234.000000001, 86400.25):
        joints = JointState(name=list(franka.ARM_JOINTS), position=[0.1] * 7)
        joints.header.stamp = sec_to_stamp(seconds)
        poses = PoseArray()
        poses.header.stamp = joints.header.stamp
        expected = joints.header.stamp.sec * 10**9 + joints.header.stamp.nanosec
        assert serialized_stamp_ns(serialize_message(joints)) == expected
        assert serialized_stamp_ns(serialize_message(poses)) == expected
