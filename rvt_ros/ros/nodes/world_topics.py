"""What a simulated world node (sim_node, maniskill_node) publishes and accepts, written once.

- `state_messages(snapshot)`: /joint_states, /sim/object_poses and /sim/object_joints of one stamp;
- `StateTopics`: those three and /clock from each snapshot, and the latched /sim/episode;
- `Pacer`: a physics loop at a period of wall time, never faster;
- `ControllerTopics`: the joint_trajectory_controller topics of panda_arm_controller and
  panda_hand_controller onto a world's `arm` and `hand` controllers (rvt_ros.sim.controller), with
  every accepted or rejected trajectory reported on /sim/controller_events.
"""
from __future__ import annotations

import threading
import time

import numpy as np
from geometry_msgs.msg import Pose, PoseArray
from rclpy.node import Node
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import JointState
from std_msgs.msg import String
from trajectory_msgs.msg import JointTrajectory

from rvt_ros.core import topics
from rvt_ros.core.franka import BASE_FRAME
from rvt_ros.ros.common import json_msg, sec_to_stamp, stamp_to_sec
from rvt_ros.ros.diagnostics import Counter, Rate
from rvt_ros.ros.qos import LATCHED, RELIABLE
from rvt_ros.sim.controller import TrajectoryError
from rvt_ros.sim.state import SceneState


def trajectory_args(msg: JointTrajectory) -> dict:
    """JointTrajectory -> JointTrajectoryController.validate() keyword arguments."""
    stamp = stamp_to_sec(msg.header.stamp)
    return {
        "joint_names": list(msg.joint_names),
        "times_s": [p.time_from_start.sec + p.time_from_start.nanosec * 1e-9 for p in msg.points],
        "positions": [np.asarray(p.positions, dtype=float) for p in msg.points],
        "velocities": [np.asarray(p.velocities, dtype=float) for p in msg.points],
        "accelerations": [np.asarray(p.accelerations, dtype=float) for p in msg.points],
        "start_s": None if stamp == 0 else stamp,  # header stamp 0: start on receipt
    }


def state_messages(snap: SceneState) -> tuple[JointState, PoseArray, JointState]:
    """One snapshot -> (/joint_states, /sim/object_poses, /sim/object_joints), one stamp, in panda_link0."""
    stamp = sec_to_stamp(snap.time_s)
    js = JointState()
    js.header.stamp = stamp
    js.header.frame_id = BASE_FRAME
    js.name = list(snap.joint_names)
    js.position = snap.joint_position.tolist()
    js.velocity = snap.joint_velocity.tolist()
    js.effort = snap.joint_effort.tolist()
    poses = PoseArray()
    poses.header.stamp = stamp
    poses.header.frame_id = BASE_FRAME
    for row in snap.object_poses:
        pose = Pose()
        pose.position.x, pose.position.y, pose.position.z = map(float, row[:3])
        pose.orientation.x, pose.orientation.y, pose.orientation.z, pose.orientation.w = map(float, row[3:])
        poses.poses.append(pose)
    oj = JointState()
    oj.header.stamp = stamp
    oj.header.frame_id = BASE_FRAME
    oj.name = list(snap.object_joint_names)
    oj.position = snap.object_joint_position.tolist()
    oj.velocity = snap.object_joint_velocity.tolist()
    oj.effort = [0.0] * len(oj.name)  # always filled (rosbags rejects Fast CDR's padded empty array)
    return js, poses, oj


class StateTopics:
    """/clock, /joint_states, /sim/object_poses and /sim/object_joints of each snapshot, one stamp;
    the latched /sim/episode. `rate` ticks at every snapshot (for diagnostics)."""

    def __init__(self, node: Node):
        self.clock = node.create_publisher(Clock, topics.CLOCK, RELIABLE)
        self.joints = node.create_publisher(JointState, topics.JOINT_STATES, RELIABLE)
        self.poses = node.create_publisher(PoseArray, topics.OBJECT_POSES, RELIABLE)
        self.object_joints = node.create_publisher(JointState, topics.OBJECT_JOINTS, RELIABLE)
        self.episodes = node.create_publisher(String, topics.EPISODE, LATCHED)
        self.rate = Rate()

    def state(self, snap: SceneState) -> None:
        self.rate.tick()
        joints, poses, object_joints = state_messages(snap)
        self.clock.publish(Clock(clock=joints.header.stamp))
        self.joints.publish(joints)
        self.poses.publish(poses)
        self.object_joints.publish(object_joints)

    def episode(self, message: dict) -> None:
        """/sim/episode, validated against its schema."""
        self.episodes.publish(json_msg("sim_episode", message))


class Pacer:
    """Holds a loop to one pass per `period_s` of wall time, never faster; a loop far behind (a
    loaded machine, rendering) starts over from now instead of bursting to catch up."""

    def __init__(self, period_s: float, give_up_s: float = 0.25):
        self.period_s, self.give_up_s = period_s, give_up_s
        self.next = time.monotonic()

    def wait(self) -> None:
        self.next += self.period_s
        delay = self.next - time.monotonic()
        if delay > 0:
            time.sleep(delay)
        elif delay < -self.give_up_s:
            self.next = time.monotonic()


class ControllerTopics:
    """Subscribes `node` to the arm and hand trajectory topics and submits each trajectory to
    `world.arm` / `world.hand` under `lock`, at `world.time_s`. A rejected trajectory changes
    nothing; it is logged, counted in `counts` and reported on /sim/controller_events."""

    def __init__(self, node: Node, world, lock: threading.Lock, counts: Counter):
        self.node, self.world, self.lock, self.counts = node, world, lock, counts
        self.pub_events = node.create_publisher(String, topics.CONTROLLER_EVENTS, RELIABLE)
        node.create_subscription(JointTrajectory, topics.ARM_TRAJECTORY, lambda m: self.on_trajectory("arm", m), RELIABLE)
        node.create_subscription(JointTrajectory, topics.HAND_TRAJECTORY, lambda m: self.on_trajectory("hand", m), RELIABLE)

    def on_trajectory(self, which: str, msg: JointTrajectory) -> None:
        name = "panda_arm_controller" if which == "arm" else "panda_hand_controller"
        try:
            args = trajectory_args(msg)
            with self.lock:
                controller = self.world.arm if which == "arm" else self.world.hand
                controller.submit(**args, now_s=self.world.time_s)
                now = self.world.time_s
        except (TrajectoryError, ValueError) as e:
            self.node.get_logger().error(f"rejected trajectory: {e}")
            self.counts.add(f"{which}_trajectories_rejected")
            self.pub_events.publish(String(data=f"{name}: rejected: {e}"))
            return
        self.pub_events.publish(String(data=f"{name}: accepted {len(msg.points)} points at {now:.4f} s"))
