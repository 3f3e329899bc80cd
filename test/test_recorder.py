"""recorder_node as a real process beside sim_node and camera_node: bags per episode, SIGKILL + repair."""
from __future__ import annotations

import json
import os
import signal
import time
from pathlib import Path

import pytest
from conftest import wait_for
from rosbags.highlevel import AnyReader

from rvt_ros.cli import main as cli
from rvt_ros.data.bag import typestore


class StatusWatch:
    """Keeps the newest /recorder/status of the test client."""

    def __init__(self, client):
        from std_msgs.msg import String

        from rvt_ros.ros.qos import LATCHED

        self.last: dict | None = None
        client.create_subscription(String, "/recorder/status", self.on, LATCHED)

    def on(self, m) -> None:
        self.last = json.loads(m.data)

    def count(self, topic: str) -> int:
        return (self.last or {}).get("topics", {}).get(topic, 0)


def read_counts(bag: Path) -> tuple[dict, dict, list]:
    counts, types, episodes = {}, {}, []
    with AnyReader([bag], default_typestore=typestore()) as r:
        for c, _, raw in r.messages():
            m = r.deserialize(raw, c.msgtype)  # every message deserializes (JointState.effort filled)
            counts[c.topic] = counts.get(c.topic, 0) + 1
            types[c.topic] = c.msgtype
            if c.topic == "/sim/episode":
                episodes.append(json.loads(m.data))
    return counts, types, episodes


def call(client, srv_type, name: str, request, timeout=20.0):
    cli_ = client.create_client(srv_type, name)
    assert cli_.wait_for_service(timeout_sec=timeout), f"{name} not available"
    future = cli_.call_async(request)
    wait_for(future.done, timeout, what=f"{name} response")
    return future.result()


def set_param(client, node: str, name: str, value: int) -> None:
    from rcl_interfaces.msg import Parameter, ParameterType, ParameterValue
    from rcl_interfaces.srv import SetParameters

    req = SetParameters.Request(parameters=[Parameter(name=name, value=ParameterValue(type=ParameterType.PARAMETER_INTEGER, integer_value=value))])
    assert call(client, SetParameters, f"/{node}/set_parameters", req).results[0].successful


@pytest.mark.timeout(240)
def test_recorder_writes_one_bag_per_episode_with_calibration(launch_node, ros_client, tmp_path):
    from std_msgs.msg import String
    from std_srvs.srv import Trigger

    from rvt_ros.ros.qos import RELIABLE

    out = tmp_path / "bags"
    launch_node("sim_node", seed=0)
    launch_node("camera_node", cameras="[front,wrist]", rate_hz=5.0, use_sim_time=True)
    rec = launch_node("recorder_node", out_dir=str(out), use_sim_time=True)
    status = StatusWatch(ros_client)
    wait_for(lambda: status.count("/cameras/wrist/depth/image_raw") >= 3, 90, what="recorded wrist images")
    pub = ros_client.create_publisher(String, "/rvt/command", RELIABLE)
    wait_for(lambda: pub.get_subscription_count() >= 1, 30, what="the recorder subscribing /rvt/command")
    for k in range(3):
        pub.publish(String(data=f"stack the blocks {k}"))
        time.sleep(0.05)
    wait_for(lambda: status.count("/rvt/command") == 3, 30, what="3 commands recorded")
    first_bag = status.last["bag"]

    set_param(ros_client, "sim_node", "seed", 1)
    assert call(ros_client, Trigger, "/sim/reset", Trigger.Request()).success
    wait_for(lambda: status.last["bag"] != first_bag and status.count("/cameras/front/color/image_raw") >= 2, 60,
             what="a second bag with images after /sim/reset")
    assert rec.stop() == 0, rec.log()

    bags = sorted(p for p in out.iterdir() if p.is_dir())
    assert [b.name.split("_t")[0] for b in bags] == ["stack_blocks_v0_s0", "stack_blocks_v0_s1"], bags
    assert all((b / "metadata.yaml").exists() for b in bags), "clean close writes metadata"
    counts, types, episodes = read_counts(bags[0])
    for cam in ("front", "wrist"):
        assert counts[f"/cameras/{cam}/color/image_raw"] >= 3 and counts[f"/cameras/{cam}/camera_info"] >= 1
        assert counts[f"/cameras/{cam}/pose"] >= 1
        assert types[f"/cameras/{cam}/depth/image_raw"] == "sensor_msgs/msg/Image"
        assert types[f"/cameras/{cam}/camera_info"] == "sensor_msgs/msg/CameraInfo"
    assert counts["/rvt/command"] == 3 and counts["/joint_states"] > 50
    assert types["/joint_states"] == "sensor_msgs/msg/JointState" and types["/sim/object_poses"] == "geometry_msgs/msg/PoseArray"
    assert episodes and {e["seed"] for e in episodes} == {0}
    counts2, _, episodes2 = read_counts(bags[1])
    assert {e["seed"] for e in episodes2} == {1}
    for cam in ("front", "wrist"):  # calibration travels with the second bag too
        assert counts2[f"/cameras/{cam}/camera_info"] >= 1 and counts2[f"/cameras/{cam}/pose"] >= 1
    assert "/rvt/command" not in counts2


@pytest.mark.timeout(180)
def test_sigkill_then_repair_keeps_flushed_messages(launch_node, ros_client, tmp_path, capsys):
    out = tmp_path / "bags"
    launch_node("sim_node")
    rec = launch_node("recorder_node", out_dir=str(out), use_sim_time=True, flush_interval_s=0.5)
    status = StatusWatch(ros_client)
    wait_for(lambda: status.count("/joint_states") >= 200, 90, what="200 recorded joint states")
    seen = dict(status.last["topics"])
    bag = Path(status.last["bag"])
    time.sleep(2.5)  # every message in `seen` is now in a flushed chunk (flush_interval_s 0.5)
    os.killpg(rec.proc.pid, signal.SIGKILL)
    rec.proc.wait()
    assert not (bag / "metadata.yaml").exists()
    assert cli(["bag", "repair", str(out)]) == 0
    counts, _, episodes = read_counts(bag)
    for topic, n in seen.items():
        assert counts.get(topic, 0) >= n, f"{topic}: {counts.get(topic, 0)} < {n} seen before the kill"
    assert episodes and episodes[0]["task"] == "stack_blocks"
    capsys.readouterr()
    assert cli(["bag", "info", str(bag)]) == 0
    text = capsys.readouterr().out
    assert f"{counts['/joint_states']:7d}  sensor_msgs/msg/JointState" in text and "seed 0" in text


@pytest.mark.timeout(180)
def test_play_a_bag_into_a_recorder_with_clock(ros_env, launch_node, ros_client, tmp_path):
    """`rvt-ros play` publishes every message (latched ones latched) and /clock; a recorder gets them all."""
    import subprocess
    import sys

    import numpy as np
    from rosgraph_msgs.msg import Clock

    from rvt_ros.data import messages as M
    from rvt_ros.data.bag import BagWriter
    from rvt_ros.ros.qos import RELIABLE

    src = tmp_path / "src"
    rng = np.random.default_rng(0)
    names = [f"panda_joint{i}" for i in range(1, 8)] + ["panda_finger_joint1", "panda_finger_joint2"]
    with BagWriter(src) as bag:
        M.add_standard_topics(bag, ["front"])
        M.write_json(bag, "/sim/episode", {"task": "stack_blocks", "variation": 0, "seed": 9, "description": "d", "bodies": [],
                                           "success": False, "start_stamp": 5.0, "stamp": 5.0}, 5_000_000_000)
        for i in range(40):  # 2 s: joint states at 20 Hz, a frame every 4th
            t = 5_000_000_000 + i * 50_000_000
            bag.write_msg("/joint_states", t, M.joint_state(t, names, rng.normal(size=9)))
            if i % 4 == 0:
                bag.write_msg("/cameras/front/color/image_raw", t, M.image(t, rng.integers(0, 255, (16, 16, 3)), "rgb8", "front_optical_frame"))
                bag.write_msg("/cameras/front/depth/image_raw", t, M.image(t, rng.random((16, 16)), "32FC1", "front_optical_frame"))
                bag.write_msg("/cameras/front/camera_info", t, M.camera_info(t, np.eye(3) * 10, 16, 16, "front_optical_frame"))
    clocks = []
    ros_client.create_subscription(Clock, "/clock", lambda m: clocks.append(m.clock.sec + m.clock.nanosec * 1e-9), RELIABLE)
    rec = launch_node("recorder_node", out_dir=str(tmp_path / "rec"))
    play = subprocess.run([sys.executable, "-m", "rvt_ros.ros.player", str(src), "--wait-subscribers", "30", "--linger", "1.5"],
                          env=ros_env, capture_output=True, text=True, timeout=120)
    assert play.returncode == 0, play.stderr
    assert "published 71 messages" in play.stdout, play.stdout
    time.sleep(1.0)
    assert rec.stop() == 0
    (bag,) = [p for p in (tmp_path / "rec").iterdir() if p.is_dir()]
    assert bag.name == "stack_blocks_v0_s9_t5.000"
    counts, _, episodes = read_counts(bag)
    assert counts == {"/sim/episode": 1, "/joint_states": 40, "/cameras/front/color/image_raw": 10,
                      "/cameras/front/depth/image_raw": 10, "/cameras/front/camera_info": 10}
    assert clocks and 5.0 <= min(clocks) and max(clocks) == pytest.approx(5.0 + 39 * 0.05, abs=0.02)
