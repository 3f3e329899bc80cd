"""sim_node as a real process: state topics, /sim/episode, the trajectory controllers, /sim/reset."""
from __future__ import annotations

import numpy as np
import pytest
from builtin_interfaces.msg import Duration
from conftest import Rec, wait_for
from geometry_msgs.msg import PoseArray
from rcl_interfaces.msg import Parameter, ParameterType, ParameterValue
from rcl_interfaces.srv import SetParameters
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import JointState
from std_msgs.msg import String
from std_srvs.srv import Trigger
from trajectory_msgs.msg import JointTrajectory, JointTrajectoryPoint

from rvt_ros.core import franka, schemas
from rvt_ros.ros.common import sec_to_stamp, stamp_to_sec
from rvt_ros.ros.qos import LATCHED, RELIABLE

STARTUP_S = 60.0  # generous: the machine is shared


def arm_q(js: JointState) -> np.ndarray:
    d = dict(zip(js.name, js.position))
    return np.array([d[n] for n in franka.ARM_JOINTS])


def trajectory(names, points, start_s: float | None = None) -> JointTrajectory:
    """points: [(time_s, positions)]; start_s: the header stamp (sim s), None: 0, start on receipt."""
    msg = JointTrajectory()
    msg.joint_names = list(names)
    if start_s is not None:
        msg.header.stamp = sec_to_stamp(start_s)
    for t, q in points:
        p = JointTrajectoryPoint()
        p.positions = [float(v) for v in q]
        p.time_from_start = Duration(sec=int(t), nanosec=int(round((t - int(t)) * 1e9)))
        msg.points.append(p)
    return msg


def start_sim(launch_node, ros_client, **params):
    sim = launch_node("sim_node", **params)
    joints = Rec(ros_client, JointState, "/joint_states")
    episode = Rec(ros_client, String, "/sim/episode", LATCHED)
    events = Rec(ros_client, String, "/sim/controller_events")
    wait_for(lambda: joints.last() is not None and episode.last() is not None, STARTUP_S, what="sim_node state")
    return sim, joints, episode, events


def wait_subscribed(pub, timeout=20.0):
    wait_for(lambda: pub.get_subscription_count() > 0, timeout, what=f"a subscriber on {pub.topic_name}")


def test_state_topics_share_stamps_and_episode_validates(launch_node, ros_client):
    sim, joints, episode, _ = start_sim(launch_node, ros_client)
    poses = Rec(ros_client, PoseArray, "/sim/object_poses")
    obj = Rec(ros_client, JointState, "/sim/object_joints")
    clock = Rec(ros_client, Clock, "/clock")
    wait_for(lambda: len(obj.all()) > 50 and len(poses.all()) > 50 and len(clock.all()) > 50, 60, what="state topics")

    ep = schemas.parse("sim_episode", episode.last().data)
    assert ep["task"] == "stack_blocks" and ep["variation"] == 0 and ep["seed"] == 0
    assert ep["description"] == "stack 2 red blocks"
    assert ep["success"] is False

    js_msgs = joints.all()
    js = js_msgs[-1]
    assert list(js.name) == list(franka.ARM_JOINTS + franka.FINGER_JOINTS)
    assert len(js.position) == len(js.velocity) == len(js.effort) == 9
    assert np.allclose(arm_q(js), franka.Q_READY, atol=0.01)

    # One identical stamp on all three topics, and >= 100 Hz in sim time.
    t_js = {stamp_to_sec(m.header.stamp) for m in js_msgs}
    t_pose = {stamp_to_sec(m.header.stamp) for m in poses.all()}
    t_obj = {stamp_to_sec(m.header.stamp) for m in obj.all()}
    common = t_js & t_pose & t_obj
    assert len(common) > 30, "the three state topics should carry the same stamps"
    steps = np.diff(sorted(t_js))
    assert np.median(steps) <= 0.01 + 1e-9
    # /clock carries the same sim times (compared as sets: the topics arrive on their own schedules)
    t_clock = {stamp_to_sec(m.clock) for m in clock.all()}
    assert len(t_clock & t_js) > 30, "/clock should tick with the state topics' stamps"

    # Poses in /sim/episode body order; the blocks rest on the table (z = half their size).
    p = poses.last().poses
    assert len(p) == len(ep["bodies"])
    for body, pose in zip(ep["bodies"], p):
        if body["kind"] == "block":
            assert pose.position.z == pytest.approx(body["size_m"][2] / 2, abs=2e-3)
    assert sim.alive()


def test_trajectory_moves_arm_and_hand(launch_node, ros_client):
    sim, joints, _, events = start_sim(launch_node, ros_client)
    arm = ros_client.create_publisher(JointTrajectory, "/panda_arm_controller/joint_trajectory", RELIABLE)
    hand = ros_client.create_publisher(JointTrajectory, "/panda_hand_controller/joint_trajectory", RELIABLE)
    wait_subscribed(arm)
    wait_subscribed(hand)
    goal = franka.Q_READY + np.array([0.3, 0.2, -0.2, 0.3, 0.2, -0.3, 0.5])
    mid = (franka.Q_READY + goal) / 2
    # Joint names in a shuffled order: the controller maps them by name.
    order = [6, 0, 5, 1, 4, 2, 3]
    names = [franka.ARM_JOINTS[i] for i in order]
    arm.publish(trajectory(names, [(0.8, mid[order]), (1.5, goal[order])]))
    hand.publish(trajectory(["panda_finger_joint1"], [(1.0, [0.01])]))
    wait_for(lambda: np.abs(arm_q(joints.last()) - goal).max() < 0.01, 60, what="the arm at the goal")
    wait_for(lambda: abs(joints.last().position[7] - 0.01) < 1e-3, 30, what="the fingers at 0.01 m")
    js = joints.last()
    assert np.abs(js.position[7] - js.position[8]) < 1e-3, "the gear constraint couples the fingers"
    assert any("panda_arm_controller: accepted" in m.data for m in events.all())
    assert sim.alive()


MALFORMED = ["unknown_joint", "nan", "times_not_increasing", "beyond_limits", "too_fast", "missing_joint"]


def malformed(case: str) -> JointTrajectory:
    names = list(franka.ARM_JOINTS)
    q = franka.Q_READY.copy()
    far = q + 0.4
    pts = [(1.0, far), (2.0, q)]
    if case == "unknown_joint":
        names[3] = "panda_joint_bogus"
    elif case == "nan":
        far = far.copy()
        far[2] = np.nan
        pts = [(1.0, far), (2.0, q)]
    elif case == "times_not_increasing":
        pts = [(2.0, far), (1.0, q)]
    elif case == "beyond_limits":
        bad = q.copy()
        bad[3] = franka.Q_MAX[3] + 0.05  # inside pybullet's URDF limit, outside the real one
        pts = [(2.0, bad)]
    elif case == "too_fast":
        pts = [(0.05, far)]
    elif case == "missing_joint":
        names = names[:6]
        pts = [(1.0, far[:6])]
    return trajectory(names, pts)


def test_malformed_trajectories_are_rejected_and_the_arm_holds(launch_node, ros_client):
    sim, joints, _, events = start_sim(launch_node, ros_client)
    arm = ros_client.create_publisher(JointTrajectory, "/panda_arm_controller/joint_trajectory", RELIABLE)
    wait_subscribed(arm)
    before = arm_q(joints.last())
    for k, case in enumerate(MALFORMED):
        arm.publish(malformed(case))
        wait_for(lambda: sum("rejected" in m.data for m in events.all()) > k, 30, what=f"the rejection of {case}")
    assert not any("accepted" in m.data for m in events.all())
    t0 = stamp_to_sec(joints.last().header.stamp)
    wait_for(lambda: stamp_to_sec(joints.last().header.stamp) > t0 + 1.0, 30, what="1 s of sim time")
    moved = max(np.abs(arm_q(m) - before).max() for m in joints.all())
    assert moved < 1e-3, f"the arm moved {moved} rad after rejected trajectories"
    log = sim.log()
    assert log.count("rejected trajectory") == len(MALFORMED)
    for reason in ("unknown joint names", "NaN", "times not increasing", "beyond its limits", "speed limit", "missing"):
        assert reason in log, reason
    assert sim.alive()


def test_reset_rebuilds_from_parameters(launch_node, ros_client):
    sim, joints, episode, _ = start_sim(launch_node, ros_client)
    poses = Rec(ros_client, PoseArray, "/sim/object_poses")
    wait_for(lambda: poses.last() is not None, 30, what="object poses")
    before = [(p.position.x, p.position.y) for p in poses.last().poses]

    setp = ros_client.create_client(SetParameters, "/sim_node/set_parameters")
    reset = ros_client.create_client(Trigger, "/sim/reset")
    assert setp.wait_for_service(timeout_sec=20) and reset.wait_for_service(timeout_sec=20)
    req = SetParameters.Request()
    req.parameters = [
        Parameter(name="variation", value=ParameterValue(type=ParameterType.PARAMETER_INTEGER, integer_value=4)),
        Parameter(name="seed", value=ParameterValue(type=ParameterType.PARAMETER_INTEGER, integer_value=7)),
    ]
    res = setp.call_async(req)
    wait_for(res.done, 20, what="set_parameters")
    assert all(r.successful for r in res.result().results)
    res = reset.call_async(Trigger.Request())
    wait_for(res.done, 30, what="/sim/reset")
    assert res.result().success, res.result().message

    wait_for(lambda: schemas.parse("sim_episode", episode.last().data)["seed"] == 7, 20, what="the new episode")
    ep = schemas.parse("sim_episode", episode.last().data)
    assert ep["variation"] == 4 and ep["description"] == "stack 3 maroon blocks"
    t_reset = ep["start_stamp"]
    wait_for(
        lambda: stamp_to_sec(poses.last().header.stamp) > t_reset + 0.1, 30, what="poses after the reset"
    )
    after = [(p.position.x, p.position.y) for p in poses.last().poses]
    assert np.abs(np.array(after) - np.array(before)).max() > 0.01, "a new seed places the blocks elsewhere"

    # An unknown task is refused, and the old scene stays.
    req.parameters = [Parameter(name="task", value=ParameterValue(type=ParameterType.PARAMETER_STRING, string_value="nope"))]
    res = setp.call_async(req)
    wait_for(res.done, 20, what="set_parameters")
    res = reset.call_async(Trigger.Request())
    wait_for(res.done, 30, what="/sim/reset")
    assert not res.result().success and "unknown task" in res.result().message
    assert schemas.parse("sim_episode", episode.last().data)["seed"] == 7
    assert sim.alive()


def test_bad_parameters_leave_the_node_up_with_the_default_scene(launch_node, ros_client):
    sim, joints, episode, _ = start_sim(launch_node, ros_client, task="no_such_task", grip_force_n=500.0)
    ep = schemas.parse("sim_episode", episode.last().data)
    assert ep["task"] == "stack_blocks"
    log = sim.log()
    assert "unknown task 'no_such_task'" in log and "grip_force_n 500.0" in log
    assert sim.alive()


@pytest.mark.parametrize("name", ["sim_node", "camera_node"])
def test_node_exits_cleanly_on_sigterm(launch_node, ros_client, name):
    import os
    import signal

    node = launch_node(name, use_sim_time=(name == "camera_node"))
    wait_for(lambda: "sim ready" in node.log() or "cameras [" in node.log(), STARTUP_S, what=f"{name} up")
    os.kill(node.proc.pid, signal.SIGTERM)
    node.proc.wait(timeout=20)
    assert node.proc.returncode in (0, -signal.SIGTERM, 130), node.log()
    assert "Traceback" not in node.log()
