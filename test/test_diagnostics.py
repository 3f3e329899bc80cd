"""/diagnostics from every node of a graph (real processes), at levels a person would expect, and
`rvt-ros diag` printing them; the helpers' rates and counts."""
from __future__ import annotations

import subprocess
import sys
import time

import pytest
from conftest import Rec, wait_for
from diagnostic_msgs.msg import DiagnosticArray

from rvt_ros.core import topics
from rvt_ros.ros.diagnostics import ERROR, LEVEL_NAMES, OK, WARN, Counter, Rate

STARTUP_S = 120.0


def test_rate_counts_recent_events_and_the_age_of_the_newest():
    rate = Rate(window_s=1.0)
    assert rate.rate_hz() == 0.0 and rate.age_s() is None
    for _ in range(40):
        rate.tick()
        time.sleep(0.02)
    assert 20 < rate.rate_hz() < 60 and rate.age_s() < 0.1
    time.sleep(1.1)
    assert rate.rate_hz() == 0.0 and rate.age_s() > 1.0
    counts = Counter()
    counts.add("refused")
    counts.add("refused", 2)
    assert counts.snapshot() == {"refused": 3}


@pytest.mark.slow
@pytest.mark.ci
@pytest.mark.timeout(400)
def test_every_node_reports_its_health_and_rvt_ros_diag_prints_it(launch_node, ros_client, ros_env):
    launch_node("sim_node")
    launch_node("executor_node", use_sim_time=True)
    launch_node("policy_node", checkpoint="none", allow_untrained=True, capture_service="none")
    launch_node("fusion_node", cameras="[front]", image_size=32)  # no camera publishes: WARN
    launch_node("camera_pose_node")  # no calibration: ERROR
    diagnostics = Rec(ros_client, DiagnosticArray, topics.DIAGNOSTICS)

    def latest() -> dict:
        return {st.hardware_id: st for m in diagnostics.all() for st in m.status}

    # sim_node and executor_node WARN when a loaded machine slows physics below 80 % of real time
    expected = {"sim_node": (OK, WARN), "executor_node": (OK, WARN), "policy_node": (OK,), "fusion_node": (WARN,), "camera_pose_node": (ERROR,)}

    def as_expected():
        now = latest()
        return all(name in now and now[name].level in levels for name, levels in expected.items())
    wait_for(as_expected, STARTUP_S, what=f"/diagnostics at the expected levels; got "
             f"{ {n: (LEVEL_NAMES.get(s.level), s.message) for n, s in latest().items()} }")
    now = latest()
    assert now["sim_node"].name == "sim_node: physics" and "stack_blocks" in now["sim_node"].message
    values = {kv.key: kv.value for kv in now["executor_node"].values}
    assert float(values["joint_states_hz"]) > 10 and values["state"] == "idle"
    assert "front: no frame yet" in now["fusion_node"].message
    assert "calibration_file" in now["camera_pose_node"].message
    policy = {kv.key: kv.value for kv in now["policy_node"].values}
    assert policy["state"] == "idle" and policy["checkpoint"] == "untrained"

    out = subprocess.run([sys.executable, "-m", "rvt_ros.cli", "diag", "-v"], env=ros_env, capture_output=True, text=True, timeout=120)
    assert out.returncode == 1, out.stdout + out.stderr  # one node is in ERROR
    lines = out.stdout.splitlines()
    for name, levels in expected.items():
        row = next(line for line in lines if line.startswith(f"{name}:"))
        assert any(LEVEL_NAMES[level] in row.split() for level in levels), row
    assert any("joint_states_hz = " in line for line in lines)


def test_diag_without_a_graph_says_so(ros_env):
    out = subprocess.run([sys.executable, "-m", "rvt_ros.cli", "diag", "--wait", "1"], env=ros_env, capture_output=True, text=True, timeout=60)
    assert out.returncode == 1 and "no /diagnostics" in out.stderr
