"""executor_node with sim_node, both real processes: actions reach their pose, invalid actions fail
with a reason and move nothing, a close grips a block that the next action lifts, a collision-
checked move goes around a tall (sensed) block, stop halts."""
from __future__ import annotations

import json
import time

import numpy as np
import pytest
from conftest import Rec, wait_for
from geometry_msgs.msg import PoseArray
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
from scipy.spatial.transform import Rotation
from sensor_msgs.msg import JointState, PointCloud2, PointField
from std_msgs.msg import String
from std_srvs.srv import Trigger
from trajectory_msgs.msg import JointTrajectory
from visualization_msgs.msg import Marker

from rvt_ros.control.collision import ObstacleCloud
from rvt_ros.control.ik import PandaIK
from rvt_ros.core import franka, schemas, topics
from rvt_ros.ros.common import stamp_to_sec
from rvt_ros.ros.qos import RELIABLE

STARTUP_S = 90.0  # generous: the machine is shared
MOVE_S = 90.0
#: Transient local like the publisher, but deep enough to keep every transition.
STATUS_QOS = QoSProfile(depth=50, reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.TRANSIENT_LOCAL)


def down(yaw_deg=0.0):
    return Rotation.from_euler("xyz", [180.0, 0.0, yaw_deg], degrees=True).as_quat().tolist()


class Rig:
    """sim_node + executor_node + the test's publishers and recorders."""

    def __init__(self, launch_node, ros_client, **executor_params):
        self.sim = launch_node("sim_node")
        self.ex = launch_node("executor_node", use_sim_time=True, **executor_params)
        self.node = ros_client
        self.joints = Rec(ros_client, JointState, "/joint_states")
        self.status = Rec(ros_client, String, "/executor/status", STATUS_QOS)
        self.arm = Rec(ros_client, JointTrajectory, topics.ARM_TRAJECTORY)
        self.hand = Rec(ros_client, JointTrajectory, "/panda_hand_controller/joint_trajectory")
        self.path = Rec(ros_client, Marker, "/executor/planned_path")
        self.episode = Rec(ros_client, String, "/sim/episode", STATUS_QOS)
        self.poses = Rec(ros_client, PoseArray, "/sim/object_poses")
        self.pub = ros_client.create_publisher(String, "/rvt/action", RELIABLE)
        self.pub_points = ros_client.create_publisher(PointCloud2, "/rvt/points", RELIABLE)
        wait_for(lambda: self.joints.last() is not None and any("ready" in m.data for m in self.status.all()), STARTUP_S, what="sim and executor up")
        wait_for(lambda: self.pub.get_subscription_count() > 0, 30, what="executor subscribed to /rvt/action")
        self.ik = PandaIK()
        self.n = 0

    def q(self, js=None):
        d = dict(zip((js or self.joints.last()).name, (js or self.joints.last()).position))
        return np.array([d[n] for n in franka.ARM_JOINTS])

    def fingers(self):
        d = dict(zip(self.joints.last().name, self.joints.last().position))
        return np.array([d[n] for n in franka.FINGER_JOINTS])

    def statuses(self, aid):
        return [schemas.parse("executor_status", m.data) for m in self.status.all() if json.loads(m.data)["id"] == aid]

    def send(self, position, quaternion, gripper_open=True, ignore_collisions=True, text=None, aid=None):
        self.n += 1
        aid = aid or f"a{self.n}"
        if text is None:
            text = json.dumps({"id": aid, "stamp": 0.0, "step": self.n, "position": list(position), "quaternion": list(quaternion),
                               "gripper_open": gripper_open, "ignore_collisions": ignore_collisions, "source": "test"})
        self.pub.publish(String(data=text))
        return aid

    def wait_done(self, aid, timeout=MOVE_S):
        def done():
            s = self.statuses(aid)
            return s[-1] if s and s[-1]["state"] in ("succeeded", "failed", "stopped") else None

        return wait_for(done, timeout, what=f"action {aid} to finish")

    def go(self, position, quaternion, **kw):
        sent_before = len(self.arm.all())
        aid = self.send(position, quaternion, **kw)
        final = self.wait_done(aid)
        if final["state"] == "failed" and final["reason"].startswith("joint states are stale"):
            # the executor process was starved on the shared test host and refused safely; the
            # refusal itself is tested in test_executor.py: send it once more
            assert len(self.arm.all()) == sent_before, "a refused action must not move the arm"
            final = self.wait_done(self.send(position, quaternion, **kw))
        assert final["state"] == "succeeded", final
        # the status can overtake the joint states still queued for this process: read the arm
        # only once a state from the settled moment has arrived
        wait_for(lambda: stamp_to_sec(self.joints.last().header.stamp) >= final["settled_stamp"], 30, what="joint states up to the settled stamp")
        return final

    def block_poses(self):
        wait_for(lambda: self.episode.last() is not None, 30, what="/sim/episode")
        ep = schemas.parse("sim_episode", self.episode.last().data)
        wait_for(lambda: self.poses.last() is not None, 30, what="object poses")
        out = {}
        for body, pose in zip(ep["bodies"], self.poses.last().poses):
            p, o = pose.position, pose.orientation
            out[body["name"]] = (np.array([p.x, p.y, p.z]), np.array([o.x, o.y, o.z, o.w]), body)
        return out


@pytest.mark.slow
@pytest.mark.ci
def test_valid_action_reaches_the_pose(launch_node, ros_client):
    rig = Rig(launch_node, ros_client)
    target, quat = [0.45, 0.12, 0.25], down(30)
    start = rig.ik.forward(rig.q())[0]
    t0 = time.monotonic()
    final = rig.go(target, quat)
    # the straight line: every measured tool position during the move lies within 5 mm of it
    from rvt_ros.control.path import line_deviation_m

    tool = np.array([rig.ik.forward(rig.q(js))[0] for t, js in rig.joints.stamped() if t >= t0])
    assert len(tool) > 50 and final["plan"] == "line"
    assert line_deviation_m(tool, start, np.array(target)) < 0.005
    dp, dr = rig.ik.pose_error(rig.q(), target, quat)
    assert dp < 0.005 and dr < 3.0, (dp, dr)
    assert final["remaining_error"]["position_m"] < 0.005 and final["remaining_error"]["rotation_deg"] < 3.0
    assert final["settled_stamp"] > 0 and "latency_s" in final["timings"]
    states = [s["state"] for s in rig.statuses(final["id"])]
    assert states[0] == "planning" and "executing" in states and states[-1] == "succeeded"
    assert rig.path.last() is not None and rig.path.last().type == Marker.LINE_STRIP
    assert rig.ex.alive() and rig.sim.alive()


@pytest.mark.slow
def test_invalid_actions_fail_and_nothing_moves(launch_node, ros_client):
    rig = Rig(launch_node, ros_client)  # default jump cap 0.6 m
    wait_for(lambda: len(rig.joints.all()) > 20, 30, what="joint states")
    q_before = rig.q()
    cases = {
        "malformed": ("{oops", "malformed action"),
        "nan": ('{"id": "nan", "stamp": 0, "position": [NaN, 0, 0.2], "quaternion": [1, 0, 0, 0], "gripper_open": true, "ignore_collisions": true}', "NaN"),
        "outside": (None, "outside the workspace", [1.4, 0.0, 0.3], down()),
        "unreachable": (None, "unreachable", [0.3, 0.0, 0.0], [0, 0, 0, 1]),
        "jump": (None, "translation jump", [0.85, 0.3, 0.1], down()),  # 0.73 m from the ready pose
    }
    for aid, (text, reason, *pose) in cases.items():
        if text is None:
            rig.send(pose[0], pose[1], aid=aid)
        else:
            rig.pub.publish(String(data=text))
        if aid == "malformed":  # no id to match: the latched status is the failure
            wait_for(lambda: json.loads(rig.status.last().data)["state"] == "failed", 30, what="malformed failure")
            final = json.loads(rig.status.last().data)
        else:
            final = rig.wait_done(aid, 30)
        assert final["state"] == "failed" and reason in final["reason"], final
    t_end = rig.joints.last().header.stamp.sec + 1.0
    wait_for(lambda: rig.joints.last().header.stamp.sec >= t_end, 30, what="a second of sim time")
    assert rig.arm.all() == [] and rig.hand.all() == []  # no trajectory was ever sent
    moved = max(np.abs(rig.q(js) - q_before).max() for js in rig.joints.all()[-50:])
    assert moved < 1e-3
    assert rig.ex.alive()


def cloud_msg(points: np.ndarray) -> PointCloud2:
    data = np.zeros(len(points), dtype=[("x", "<f4"), ("y", "<f4"), ("z", "<f4"), ("rgb", "<f4")])
    data["x"], data["y"], data["z"] = points.T
    msg = PointCloud2()
    msg.header.frame_id = franka.BASE_FRAME
    msg.height, msg.width = 1, len(points)
    msg.fields = [PointField(name=n, offset=4 * i, datatype=PointField.FLOAT32, count=1) for i, n in enumerate(("x", "y", "z", "rgb"))]
    msg.point_step, msg.row_step = 16, 16 * len(points)
    msg.is_dense = True
    msg.data = data.tobytes()
    return msg


def tall_block(center_xy, size, height):
    g = np.arange(-size / 2, size / 2 + 1e-9, 0.01)
    z = np.arange(0.0, height + 1e-9, 0.01)
    x, y, zz = np.meshgrid(center_xy[0] + g, center_xy[1] + g, z)
    return np.stack([x.ravel(), y.ravel(), zz.ravel()], 1)


@pytest.mark.slow
def test_close_grips_a_block_and_the_next_action_lifts_it(launch_node, ros_client):
    rig = Rig(launch_node, ros_client)
    blocks = rig.block_poses()
    name = next(n for n, (_, _, b) in blocks.items() if b["kind"] == "block")
    pos, quat, body = blocks[name]
    yaw = np.degrees(Rotation.from_quat(quat).as_euler("xyz")[2])
    grasp = down(yaw)
    rig.go(pos + [0, 0, 0.12], grasp, gripper_open=True)
    # the sensed scene: the block itself and the table; neither may block a top-down grasp
    size = body["size_m"][0]
    cube = tall_block(pos[:2], size, size)
    tx, ty = np.meshgrid(np.arange(0.2, 0.85, 0.01), np.arange(-0.35, 0.35, 0.01))
    wait_for(lambda: rig.pub_points.get_subscription_count() > 0, 30, what="executor subscribed to /rvt/points")
    rig.pub_points.publish(cloud_msg(np.vstack([cube, np.stack([tx.ravel(), ty.ravel(), np.zeros(tx.size)], 1)])))
    time.sleep(1.0)
    rig.go(pos + [0, 0, 0.0], grasp, gripper_open=True, ignore_collisions=False)
    final = rig.go(pos, grasp, gripper_open=False)
    assert final["grasped"] is True, final
    assert rig.fingers().sum() == pytest.approx(body["size_m"][0], abs=0.01)
    rig.go(pos + [0, 0, 0.15], grasp, gripper_open=False)
    lifted = rig.block_poses()[name][0]
    assert lifted[2] > pos[2] + 0.1, f"block at {lifted}, started at {pos}"
    # release: the hand controller's set point is at "closed" while the block holds the fingers
    # apart; the open goal must still be accepted
    final = rig.go(pos + [0, 0, 0.15], grasp, gripper_open=True)
    assert final["grasped"] is False and np.all(rig.fingers() > 0.035), rig.fingers()


@pytest.mark.slow
def test_collision_checked_move_goes_around_a_tall_block(launch_node, ros_client):
    rig = Rig(launch_node, ros_client)
    rig.go([0.55, -0.25, 0.1], down())
    block = tall_block((0.55, 0.0), 0.06, 0.2)
    tx, ty = np.meshgrid(np.arange(0.2, 0.85, 0.01), np.arange(-0.35, 0.35, 0.01))
    table = np.stack([tx.ravel(), ty.ravel(), np.zeros(tx.size)], 1)
    wait_for(lambda: rig.pub_points.get_subscription_count() > 0, 30, what="executor subscribed to /rvt/points")
    rig.pub_points.publish(cloud_msg(np.vstack([block, table])))
    time.sleep(1.0)
    t0 = time.monotonic()
    final = rig.go([0.55, 0.25, 0.1], down(), ignore_collisions=False)
    assert final["plan"].count("line") >= 3, final  # up, over, down: a detour
    obs = ObstacleCloud(block)
    moving = np.arange(2, 11)
    clear = min(
        obs.clearance_m(*rig.ik.capsules(rig.q(js)), moving) for t, js in rig.joints.stamped() if t >= t0
    )
    assert clear > 0.0, f"the arm's capsules came {-clear * 1000:.0f} mm into the block"
    dp, _ = rig.ik.pose_error(rig.q(), [0.55, 0.25, 0.1], down())
    assert dp < 0.005


@pytest.mark.slow
def test_stop_halts_and_holds(launch_node, ros_client):
    rig = Rig(launch_node, ros_client, speed_scale=0.2, accel_scale=0.2)
    stop = ros_client.create_client(Trigger, "/executor/stop")
    assert stop.wait_for_service(timeout_sec=30)
    aid = rig.send([0.6, -0.25, 0.1], down())
    wait_for(lambda: any(s["state"] == "executing" for s in rig.statuses(aid)), 60, what="executing")
    wait_for(lambda: np.abs(rig.q() - franka.Q_READY).max() > 0.05, 60, what="the arm moving")
    res = stop.call_async(Trigger.Request())
    wait_for(res.done, 30, what="/executor/stop")
    assert rig.wait_done(aid, 30)["state"] == "stopped"
    def still():
        js = rig.joints.last()
        return np.max(np.abs(np.array(js.velocity[:7]))) < 0.01
    wait_for(still, 30, what="the arm at rest")
    q_stop = rig.q()
    t_end = rig.joints.last().header.stamp.sec + 1.5
    wait_for(lambda: rig.joints.last().header.stamp.sec >= t_end, 30, what="sim time")
    assert np.abs(rig.q() - q_stop).max() < 2e-3  # holds
    goal = rig.ik.solve([0.6, -0.25, 0.1], down(), franka.Q_READY)
    assert np.abs(q_stop - goal).max() > 0.05  # it did not just finish the move


def test_a_stop_while_the_action_is_planned_halts_it_at_once(launch_node, ros_client):
    """/executor/stop asked while an action is still being planned answers at once, and the plan
    that then goes out is halted: the action ends stopped and the arm barely moves."""
    rig = Rig(launch_node, ros_client, speed_scale=0.2, accel_scale=0.2)
    stop = ros_client.create_client(Trigger, "/executor/stop")
    assert stop.wait_for_service(timeout_sec=30)
    q0 = rig.q()
    aid = rig.send([0.6, -0.25, 0.1], down())
    wait_for(lambda: any(s["state"] == "planning" for s in rig.statuses(aid)), 60, period=0.005, what="planning")
    res = stop.call_async(Trigger.Request())
    wait_for(res.done, 10, what="/executor/stop")
    assert res.result().success
    assert rig.wait_done(aid, 30)["state"] == "stopped"
    t_end = rig.joints.last().header.stamp.sec + 1.5
    wait_for(lambda: rig.joints.last().header.stamp.sec >= t_end, 30, what="sim time")
    assert np.abs(rig.q() - q0).max() < 0.02  # the move (over 0.5 rad) never ran


@pytest.mark.slow
def test_dry_run_publishes_the_path_and_does_not_move(launch_node, ros_client):
    rig = Rig(launch_node, ros_client, dry_run=True)
    q_before = rig.q()
    final = rig.go([0.5, 0.1, 0.2], down())
    assert "dry run" in final["reason"] and final["dry_run"] is True
    wait_for(lambda: rig.path.last() is not None, 30, what="the planned path")
    assert len(rig.path.last().points) > 10
    time.sleep(1.0)
    assert rig.arm.all() == [] and np.abs(rig.q() - q_before).max() < 1e-3


@pytest.mark.slow
def test_pick_and_lift_with_the_sensed_cloud(launch_node, ros_client):
    """The whole sensing path: camera_node + fusion_node feed /rvt/points (the arm included, as
    cameras see it); every move is collision-checked against it and none is falsely blocked."""
    rig = Rig(launch_node, ros_client)
    launch_node("camera_node", use_sim_time=True)
    launch_node("fusion_node", use_sim_time=True)
    clouds = Rec(ros_client, PointCloud2, "/rvt/points")
    wait_for(lambda: len(clouds.all()) >= 2, STARTUP_S, what="fused clouds on /rvt/points")
    blocks = rig.block_poses()
    name = next(n for n, (_, _, b) in blocks.items() if b["kind"] == "block")
    pos, quat, body = blocks[name]
    grasp = down(np.degrees(Rotation.from_quat(quat).as_euler("xyz")[2]))

    def fresh_cloud():  # a cloud sensed after the arm settled
        n = len(clouds.all())
        wait_for(lambda: len(clouds.all()) >= n + 2, 60, what="a fresh cloud")

    final = rig.go(pos + [0, 0, 0.12], grasp, ignore_collisions=False)
    assert final["obstacle_points"] > 500, final  # it did check against the sensed scene
    fresh_cloud()
    rig.go(pos, grasp, ignore_collisions=False)
    final = rig.go(pos, grasp, gripper_open=False)
    assert final["grasped"] is True, final
    fresh_cloud()
    rig.go(pos + [0, 0, 0.15], grasp, gripper_open=False, ignore_collisions=False)
    lifted = rig.block_poses()[name][0]
    assert lifted[2] > pos[2] + 0.1, f"block at {lifted}, started at {pos}"


#: /joint_states velocities are the physics engine's, of an arm tracking its set point under PD
#: control, so they carry a little noise on top of the commanded profile: slack on the limit per
#: sample, as a fraction of it plus an absolute rad/s.
ACCEL_TOLERANCE, VELOCITY_NOISE_RAD_S = 0.10, 0.02


@pytest.mark.slow
@pytest.mark.ci
def test_a_new_action_while_moving_replaces_the_running_one_smoothly(launch_node, ros_client):
    rig = Rig(launch_node, ros_client)
    first = rig.send([0.6, -0.25, 0.1], down())
    wait_for(lambda: any(s["state"] == "executing" for s in rig.statuses(first)), 60, what="executing")
    wait_for(lambda: np.abs(np.array(rig.joints.last().velocity[:7])).max() > 0.3, 60, what="the arm moving fast")
    t_switch = stamp_to_sec(rig.joints.last().header.stamp)
    second = rig.send([0.45, 0.15, 0.3], down(20))
    assert rig.wait_done(second)["state"] == "succeeded"
    ended = rig.wait_done(first, 5)
    assert ended["state"] == "stopped" and ended["reason"] == f"preempted by action {second!r}"
    wait_for(lambda: stamp_to_sec(rig.joints.last().header.stamp) >= rig.wait_done(second)["settled_stamp"], 30, what="settled joint states")
    dp, dr = rig.ik.pose_error(rig.q(), [0.45, 0.15, 0.3], down(20))
    assert dp < 0.005 and dr < 3.0, (dp, dr)  # the second goal is reached
    samples = [(stamp_to_sec(js.header.stamp), rig.q(js), np.array([dict(zip(js.name, js.velocity))[j] for j in franka.ARM_JOINTS]))
               for _, js in rig.joints.stamped()]
    samples = [s for s in samples if s[0] >= t_switch - 0.5]
    t = np.array([s[0] for s in samples])
    v = np.stack([s[2] for s in samples])
    dt = np.diff(t)[:, None]
    ok = dt[:, 0] > 0
    limit = franka.DDQ_MAX * dt * (1 + ACCEL_TOLERANCE) + VELOCITY_NOISE_RAD_S
    jumps = np.abs(np.diff(v, axis=0)) - limit
    assert len(t) > 100 and (jumps[ok] <= 0).all(), f"velocity jump {jumps[ok].max():.3f} rad/s over the limit"
