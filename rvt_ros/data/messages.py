"""ROS-free builders of the recorded messages (rosbags message objects), for in-process writers such as
`rvt-ros generate`: the same topics, types, encodings and frames as sim_node / camera_node publish live.

    from rvt_ros.data.bag import BagWriter
    from rvt_ros.data import messages as M
    with BagWriter(path) as bag:
        M.add_standard_topics(bag, cameras=["front", "wrist"])
        M.write_state(bag, world.snapshot())                  # /joint_states, /sim/object_poses, /sim/object_joints
        M.write_frames(bag, world.frames(specs), t_ns)        # per camera: color, depth, camera_info, pose
        M.write_json(bag, topics.EPISODE, world.episode(), t_ns)
        M.write_trajectory(bag, topics.HAND_TRAJECTORY, names, times_s, positions, t_ns)

Every timestamp is ns of sim time; header stamps equal the log time, as a live recording under
use_sim_time has them (up to transport delay).
"""
from __future__ import annotations

import functools
import json

import numpy as np
from scipy.spatial.transform import Rotation

from rvt_ros.core import schemas, topics
from rvt_ros.core.franka import BASE_FRAME
from rvt_ros.data.bag import BagWriter, header, msg

#: topic -> (type, latched) of everything a demonstration bag holds besides the camera topics
STANDARD_TOPICS = {
    topics.EPISODE: ("std_msgs/msg/String", True),
    topics.JOINT_STATES: ("sensor_msgs/msg/JointState", False),
    topics.OBJECT_POSES: ("geometry_msgs/msg/PoseArray", False),
    topics.OBJECT_JOINTS: ("sensor_msgs/msg/JointState", False),
    topics.COMMAND: ("std_msgs/msg/String", False),
    topics.ACTION: ("std_msgs/msg/String", False),
    topics.EXECUTOR_STATUS: ("std_msgs/msg/String", True),
    topics.ARM_TRAJECTORY: ("trajectory_msgs/msg/JointTrajectory", False),
    topics.HAND_TRAJECTORY: ("trajectory_msgs/msg/JointTrajectory", False),
}


def camera_topics(name: str) -> dict[str, tuple[str, bool]]:
    topic = functools.partial(topics.camera_topic, name)
    return {
        topic("color"): ("sensor_msgs/msg/Image", False),
        topic("depth"): ("sensor_msgs/msg/Image", False),
        topic("camera_info"): ("sensor_msgs/msg/CameraInfo", True),
        topic("pose"): ("geometry_msgs/msg/PoseStamped", True),
    }


def add_standard_topics(bag: BagWriter, cameras=()) -> None:
    """Register the standard topics and those of `cameras` with their types and QoS (latched or not)."""
    by_topic = dict(STANDARD_TOPICS)
    for c in cameras:
        by_topic.update(camera_topics(c))
    for topic, (msgtype, latched) in by_topic.items():
        bag.add_topic(topic, msgtype, latched=latched)


def _f64(values) -> np.ndarray:
    return np.ascontiguousarray(np.asarray(values, dtype=np.float64).reshape(-1))


def joint_state(t_ns: int, names, position, velocity=None, effort=None):
    n = len(names)
    # effort always filled: Fast CDR's padded empty trailing float64[] is what rosbags rejects
    return msg("sensor_msgs/msg/JointState", header=header(t_ns, BASE_FRAME), name=list(names), position=_f64(position),
               velocity=_f64(velocity if velocity is not None else np.zeros(n)),
               effort=_f64(effort if effort is not None and len(effort) == n else np.zeros(n)))


def pose(position, quaternion_xyzw):
    p, q = np.asarray(position, dtype=float), np.asarray(quaternion_xyzw, dtype=float)
    return msg("geometry_msgs/msg/Pose", position=msg("geometry_msgs/msg/Point", x=float(p[0]), y=float(p[1]), z=float(p[2])),
               orientation=msg("geometry_msgs/msg/Quaternion", x=float(q[0]), y=float(q[1]), z=float(q[2]), w=float(q[3])))


def pose_stamped(t_ns: int, T: np.ndarray, frame_id: str = BASE_FRAME):
    T = np.asarray(T, dtype=float)
    return msg("geometry_msgs/msg/PoseStamped", header=header(t_ns, frame_id), pose=pose(T[:3, 3], Rotation.from_matrix(T[:3, :3]).as_quat()))


def image(t_ns: int, array: np.ndarray, encoding: str, frame_id: str):
    """rgb8 (H, W, 3) uint8 or 32FC1 (H, W) float32 -> sensor_msgs/Image (little endian)."""
    a = np.ascontiguousarray(array, dtype=np.uint8 if encoding == "rgb8" else np.float32)
    h, w = a.shape[:2]
    return msg("sensor_msgs/msg/Image", header=header(t_ns, frame_id), height=h, width=w, encoding=encoding, is_bigendian=0,
               step=a.strides[0], data=a.reshape(-1).view(np.uint8))


def camera_info(t_ns: int, K: np.ndarray, width: int, height: int, frame_id: str):
    """Plumb-bob, no distortion, K as camera_node sends it (pixel (0, 0) at the first pixel's centre)."""
    K = np.asarray(K, dtype=float).reshape(3, 3)
    P = np.zeros((3, 4))
    P[:, :3] = K
    return msg("sensor_msgs/msg/CameraInfo", header=header(t_ns, frame_id), height=int(height), width=int(width),
               distortion_model="plumb_bob", d=np.zeros(5), k=_f64(K), r=_f64(np.eye(3)), p=_f64(P), binning_x=0, binning_y=0,
               roi=msg("sensor_msgs/msg/RegionOfInterest", x_offset=0, y_offset=0, height=0, width=0, do_rectify=False))


def string(text: str):
    return msg("std_msgs/msg/String", data=text)


def joint_trajectory(t_ns: int, names, times_s, positions, velocities=None, accelerations=None, start_on_receipt: bool = True):
    """trajectory_msgs/JointTrajectory; header stamp 0 = start on receipt (as executor_node sends)."""
    points = []
    for i, t in enumerate(np.asarray(times_s, dtype=float)):
        ns = int(round(t * 1e9))
        points.append(msg(
            "trajectory_msgs/msg/JointTrajectoryPoint", positions=_f64(positions[i]),
            velocities=_f64(velocities[i]) if velocities is not None else np.zeros(0),
            accelerations=_f64(accelerations[i]) if accelerations is not None else np.zeros(0), effort=np.zeros(0),
            time_from_start=msg("builtin_interfaces/msg/Duration", sec=ns // 1_000_000_000, nanosec=ns % 1_000_000_000)))
    return msg("trajectory_msgs/msg/JointTrajectory", header=header(0 if start_on_receipt else t_ns, BASE_FRAME),
               joint_names=list(names), points=points)


# ------------------------------------------------------------------------------------ writers
def write_state(bag: BagWriter, snap, t_ns: int | None = None) -> None:
    """rvt_ros.sim.world.SceneState -> /joint_states, /sim/object_poses, /sim/object_joints (one stamp)."""
    t_ns = int(round(snap.time_s * 1e9)) if t_ns is None else int(t_ns)
    bag.write_msg(topics.JOINT_STATES, t_ns, joint_state(t_ns, snap.joint_names, snap.joint_position, snap.joint_velocity, snap.joint_effort))
    poses = [pose(r[:3], r[3:]) for r in np.asarray(snap.object_poses).reshape(-1, 7)]
    bag.write_msg(topics.OBJECT_POSES, t_ns, msg("geometry_msgs/msg/PoseArray", header=header(t_ns, BASE_FRAME), poses=poses))
    bag.write_msg(topics.OBJECT_JOINTS, t_ns, joint_state(t_ns, snap.object_joint_names, snap.object_joint_position, snap.object_joint_velocity))


def write_frames(bag: BagWriter, frames: dict, t_ns: int | None = None) -> int:
    """{name: rvt_ros.sim.camera.Frame} -> per camera color, depth, camera_info and pose; returns the stamp (ns)."""
    for name, f in frames.items():
        stamp = int(round(f.stamp_s * 1e9)) if t_ns is None else int(t_ns)
        frame_id = f"{name}_optical_frame"
        topic = functools.partial(topics.camera_topic, name)
        if not bag.has_topic(topic("color")):
            for name_, (msgtype, latched) in camera_topics(name).items():
                bag.add_topic(name_, msgtype, latched=latched)
        bag.write_msg(topic("color"), stamp, image(stamp, f.rgb, "rgb8", frame_id))
        bag.write_msg(topic("depth"), stamp, image(stamp, f.depth, "32FC1", frame_id))
        h, w = f.depth.shape
        bag.write_msg(topic("camera_info"), stamp, camera_info(stamp, f.K, w, h, frame_id))
        bag.write_msg(topic("pose"), stamp, pose_stamped(stamp, f.pose))
    return stamp


def write_json(bag: BagWriter, topic: str, message: dict, t_ns: int, schema: str | None = None) -> None:
    """A JSON std_msgs/String; with schema, validated first (rvt_ros.core.schemas)."""
    if schema is not None:
        text = schemas.dumps(schema, message)
    else:
        text = json.dumps(message)
    bag.write_msg(topic, t_ns, string(text))


def write_trajectory(bag: BagWriter, topic: str, names, times_s, positions, t_ns: int, velocities=None, accelerations=None) -> None:
    bag.write_msg(topic, t_ns, joint_trajectory(t_ns, names, times_s, positions, velocities, accelerations))
