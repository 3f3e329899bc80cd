"""Managed nodes (real processes): policy_node and executor_node held inactive take no work until
`rvt-ros lifecycle NODE activate`; deactivate ends what runs; a transition the state does not
have, or a configure that fails, is refused with a reason and the node stays up; the launcher
brings managed nodes to active, again after a respawn, unless the profile holds them inactive."""
from __future__ import annotations

import json
import os
import signal
import subprocess
import sys

import numpy as np
import pytest
from conftest import Rec, wait_for
from std_msgs.msg import String

from rvt_ros.core import franka, schemas, topics
from rvt_ros.ros.qos import RELIABLE, latched

STARTUP_S = 120.0


def lifecycle(env, *args) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "rvt_ros.cli", "lifecycle", *args], env=env, capture_output=True, text=True, timeout=120)


def policy_statuses(ros_client) -> Rec:
    return Rec(ros_client, String, topics.POLICY_STATUS, latched(200), lambda m: schemas.parse("policy_status", m.data))


def last_where(rec: Rec, since: int, predicate, what: str, timeout: float = 30.0):
    return wait_for(lambda: next((s for s in reversed(rec.all()[since:]) if predicate(s)), None), timeout, what=what)


def test_policy_node_held_inactive_takes_commands_only_while_active(launch_node, ros_client, ros_env):
    node = launch_node("policy_node", checkpoint="none", allow_untrained=True, capture_service="none", autostart=False)
    status = policy_statuses(ros_client)
    pub = ros_client.create_publisher(String, topics.COMMAND, RELIABLE)
    last_where(status, 0, lambda s: s.get("lifecycle") == "inactive", "policy_node inactive", STARTUP_S)
    wait_for(lambda: pub.get_subscription_count() > 0, 30, what="policy_node subscribed")
    assert lifecycle(ros_env, "policy_node").stdout.strip() == "policy_node: inactive"

    n = len(status.all())
    pub.publish(String(data="stack 2 red blocks"))
    refused = last_where(status, n, lambda s: "rejected command" in s["reason"], "refusal while inactive")
    assert "not active" in refused["reason"] and "rvt-ros lifecycle policy_node activate" in refused["reason"]

    twice = lifecycle(ros_env, "policy_node", "configure")  # configured already
    assert twice.returncode == 1 and "refused" in twice.stderr and node.alive()

    assert lifecycle(ros_env, "policy_node", "activate").stdout.strip() == "policy_node: inactive -> active"
    n = len(status.all())
    pub.publish(String(data="stack 2 red blocks"))
    running = last_where(status, n, lambda s: s["state"] == "waiting_for_views", "the episode after activate")
    assert running["command"] == "stack 2 red blocks" and running["lifecycle"] == "active"
    assert lifecycle(ros_env, "policy_node", "activate").returncode == 1  # active already

    n = len(status.all())
    assert lifecycle(ros_env, "policy_node", "deactivate").returncode == 0
    ended = last_where(status, n, lambda s: s["state"] == "stopped", "the episode ended by deactivate")
    assert ended["reason"] == "deactivated (lifecycle)" and ended["command"] == "stack 2 red blocks"
    assert lifecycle(ros_env, "policy_node", "cleanup").stdout.strip() == "policy_node: inactive -> unconfigured"
    assert lifecycle(ros_env, "policy_node", "configure").stdout.strip() == "policy_node: unconfigured -> inactive"
    assert node.alive()


def test_a_policy_whose_configure_fails_stays_up_unconfigured_and_says_why(launch_node, ros_client, ros_env, tmp_path):
    node = launch_node("policy_node", checkpoint=str(tmp_path / "nope"), capture_service="none")
    status = policy_statuses(ros_client)
    s = last_where(status, 0, lambda s: s["state"] == "error", "the configure failure", STARTUP_S)
    assert s["lifecycle"] == "unconfigured" and "nope" in s["reason"]
    assert lifecycle(ros_env, "policy_node").stdout.strip() == "policy_node: unconfigured"
    assert lifecycle(ros_env, "policy_node", "activate").returncode == 1
    retry = lifecycle(ros_env, "policy_node", "configure")
    assert retry.returncode == 1 and "unconfigured" in retry.stderr
    assert node.alive()


def test_an_executor_whose_configure_fails_stays_up_unconfigured_and_says_why(launch_node, ros_client, ros_env):
    node = launch_node("executor_node", workspace_size=-1.0)
    statuses = Rec(ros_client, String, topics.EXECUTOR_STATUS, latched(200), lambda m: json.loads(m.data))
    s = last_where(statuses, 0, lambda s: s["state"] == "failed", "the configure failure", STARTUP_S)
    assert s["lifecycle"] == "unconfigured" and "cannot configure the executor" in s["reason"] and "workspace size" in s["reason"]
    assert lifecycle(ros_env, "executor_node").stdout.strip() == "executor_node: unconfigured"
    assert lifecycle(ros_env, "executor_node", "activate").returncode == 1 and node.alive()


@pytest.mark.slow
@pytest.mark.ci
def test_executor_node_held_inactive_moves_nothing_and_deactivate_brakes_the_arm(launch_node, ros_client, ros_env):
    from sensor_msgs.msg import JointState

    launch_node("sim_node")
    launch_node("executor_node", use_sim_time=True, autostart=False, speed_scale=0.2, accel_scale=0.2)
    joints = Rec(ros_client, JointState, topics.JOINT_STATES)
    statuses = Rec(ros_client, String, topics.EXECUTOR_STATUS, latched(200), lambda m: json.loads(m.data))
    pub = ros_client.create_publisher(String, topics.ACTION, RELIABLE)
    wait_for(lambda: joints.last() is not None and pub.get_subscription_count() > 0, STARTUP_S, what="sim and executor up")

    def q():
        d = dict(zip(joints.last().name, joints.last().position))
        return np.array([d[j] for j in franka.ARM_JOINTS])

    def send(aid):
        pub.publish(String(data=json.dumps({"id": aid, "stamp": 0.0, "position": [0.6, -0.25, 0.1], "quaternion": [1.0, 0.0, 0.0, 0.0],
                                            "gripper_open": True, "ignore_collisions": True, "source": "test"})))

    q0 = q()
    send("while_inactive")
    refused = last_where(statuses, 0, lambda s: s["id"] == "while_inactive", "the refusal")
    assert refused["state"] == "failed" and "not active" in refused["reason"] and refused["lifecycle"] == "inactive"
    assert np.abs(q() - q0).max() < 1e-3
    assert lifecycle(ros_env, "executor_node", "activate").returncode == 0
    send("moving")
    wait_for(lambda: np.abs(q() - q0).max() > 0.05, 60, what="the arm moving")
    assert lifecycle(ros_env, "executor_node", "deactivate").returncode == 0
    stopped = last_where(statuses, 0, lambda s: s["id"] == "moving" and s["state"] in ("stopped", "succeeded", "failed"), "the action ended")
    assert stopped["state"] == "stopped"
    wait_for(lambda: np.abs(np.array(joints.last().velocity[:7])).max() < 0.01, 30, what="the arm at rest")
    send("after_deactivate")
    assert last_where(statuses, 0, lambda s: s["id"] == "after_deactivate", "the refusal")["state"] == "failed"


@pytest.mark.slow
@pytest.mark.ci
def test_the_launcher_brings_managed_nodes_active_again_after_a_respawn_unless_held(ros_domain, tmp_path):
    from rvt_ros.ros.launcher import Launcher, Profile

    profile = Profile.from_dict({"nodes": [
        {"name": "policy_node", "parameters": {"checkpoint": "none", "allow_untrained": True, "capture_service": "none"},
         "respawn": True, "respawn_delay": 0.5},
        {"name": "executor_node", "active": False},
    ]}, name="managed")
    with Launcher(profile, domain_id=ros_domain, log_dir=tmp_path / "logs", output="log") as launch:
        env = dict(os.environ, **launch.env)

        def state(name):
            out = lifecycle(env, name, "--timeout", "30")
            return out.stdout.strip().split(": ")[-1] if out.returncode == 0 else None
        wait_for(lambda: state("policy_node") == "active", STARTUP_S, what="policy_node active")
        assert state("executor_node") == "inactive"
        os.kill(launch.pid("policy_node"), signal.SIGKILL)
        wait_for(lambda: launch.restarts("policy_node") == 1 and launch.alive("policy_node"), 60, what="the respawn")
        wait_for(lambda: state("policy_node") == "active", STARTUP_S, what="policy_node active after its respawn")
