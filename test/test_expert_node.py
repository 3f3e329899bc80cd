"""expert_node through ROS: sim_node + camera_node + executor_node + expert_node, all real processes.
A stack_blocks demonstration succeeds, each action decided from a frame set stamped after the
previous action settled, exactly like policy_node's actions."""
from __future__ import annotations

import pytest
from conftest import Rec, wait_for
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
from sensor_msgs.msg import Image
from std_msgs.msg import String

from rvt_ros.core import schemas
from rvt_ros.ros.qos import LATCHED, RELIABLE, RELIABLE_SHALLOW

STARTUP_S = 120.0
HISTORY = QoSProfile(depth=200, reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.TRANSIENT_LOCAL)



def test_without_an_episode_the_command_is_refused(launch_node, ros_client):
    node = launch_node("expert_node", capture_service="none")
    status = Rec(ros_client, String, "/rvt/status", HISTORY, lambda m: schemas.parse("policy_status", m.data))
    wait_for(lambda: any(s["state"] == "idle" for s in status.all()), STARTUP_S, what="expert_node idle")
    pub = ros_client.create_publisher(String, "/rvt/command", RELIABLE)
    wait_for(lambda: pub.get_subscription_count() > 0, 30, what="expert_node subscribed")
    pub.publish(String(data="stack 2 red blocks"))
    s = wait_for(lambda: next((s for s in status.all() if "rejected command" in s["reason"]), None), 30, what="rejection")
    assert "/sim/episode" in s["reason"] and s["state"] == "idle"
    assert node.alive()


# Not in `make test` (no `ci` mark): it failed intermittently. Two causes were seen on 2026-12-15: the first
# /rvt/action sent and never planned, as when DDS has not matched the executor yet (episode nodes now hold
# actions until an executor subscribes), and the command sent before the expert had heard /sim/episode, so
# it was refused (the test now waits for the status's episode_start_stamp). Not yet rerun often enough to
# put it back in CI.
# The same expert + executor logic runs in CI in process (test_episode, test_dataset, test_generate).
@pytest.mark.slow
def test_stack_blocks_demonstration_succeeds_through_ros(launch_node, ros_client):
    launch_node("sim_node", task="stack_blocks", variation=0, seed=1)
    launch_node("camera_node", use_sim_time=True, cameras="front", width=64, height=64, rate_hz=5.0)
    launch_node("executor_node", use_sim_time=True)
    expert = launch_node("expert_node", use_sim_time=True, camera="front")
    status = Rec(ros_client, String, "/rvt/status", HISTORY, lambda m: schemas.parse("policy_status", m.data))
    actions = Rec(ros_client, String, "/rvt/action", RELIABLE, lambda m: schemas.parse("keyframe_action", m.data))
    execs = Rec(ros_client, String, "/executor/status", HISTORY, lambda m: schemas.parse("executor_status", m.data))
    episodes = Rec(ros_client, String, "/sim/episode", LATCHED, lambda m: schemas.parse("sim_episode", m.data))
    frames = Rec(ros_client, Image, "/cameras/front/depth/image_raw", RELIABLE_SHALLOW,
                 lambda m: m.header.stamp.sec + m.header.stamp.nanosec * 1e-9)
    # idle on the scene: a command sent before the expert heard /sim/episode is refused
    wait_for(lambda: any(s["state"] == "idle" and s["episode_start_stamp"] is not None for s in status.all()), STARTUP_S,
             what="expert_node idle on the sim's scene")
    wait_for(lambda: episodes.all() and frames.all() and execs.all(), STARTUP_S, what="sim, camera and executor up")
    pub = ros_client.create_publisher(String, "/rvt/command", RELIABLE)
    wait_for(lambda: pub.get_subscription_count() > 0, 30, what="expert_node subscribed")
    description = episodes.all()[-1]["description"]
    pub.publish(String(data=description))
    final = wait_for(lambda: next((s for s in status.all() if s["state"] in ("succeeded", "failed", "stopped")), None),
                     240, what="the demonstration to end")
    assert final["state"] == "succeeded", (final, [(e["id"], e["state"], e["reason"]) for e in execs.all()])
    assert episodes.all()[-1]["success"]
    acts = actions.all()
    assert len(acts) >= 10  # 2 blocks x (approach, grasp, lift, carry, place[, retreat])
    by_id = {e["id"]: e for e in execs.all() if e["state"] == "succeeded"}
    previous_settled = None
    for k, a in enumerate(acts):
        schemas.validate("keyframe_action", a)
        assert a["step"] == k and a["source"] == "expert" and a["command"] == description
        # decided from a camera frame set that exists, stamped after the previous action settled
        assert any(abs(a["observation_stamp"] - t) < 1e-6 for t in frames.all()), a["observation_stamp"]
        if previous_settled is not None:
            assert a["observation_stamp"] > previous_settled
        if a["id"] in by_id:
            previous_settled = by_id[a["id"]]["settled_stamp"]
    assert expert.alive()
