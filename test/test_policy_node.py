"""policy_node as a real process with an untrained cpu-preset model. The test plays fusion_node and
executor_node: it publishes views (+ their latched config) and executor statuses, so the
observation rule (views stamped after settled_stamp) is checked exactly."""
from __future__ import annotations

import json
import re
import time

import numpy as np
import pytest
import torch
from conftest import Rec, wait_for
from geometry_msgs.msg import PoseStamped
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
from sensor_msgs.msg import Image
from std_msgs.msg import String
from std_srvs.srv import Trigger

from rvt_ros.core import schemas
from rvt_ros.core.images import decode_image
from rvt_ros.core.workspace import Workspace
from rvt_ros.perception.render import OrthoRenderer, stack_views
from rvt_ros.ros.common import json_msg, numpy_to_image, sec_to_stamp
from rvt_ros.ros.qos import LATCHED, RELIABLE

STARTUP_S = 120.0  # loading torch + the text encoder on a shared machine
STATUS_QOS = QoSProfile(depth=100, reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.TRANSIENT_LOCAL)
CPU_SIZE = 110  # MVTConfig.cpu().image_size: the untrained agent's renderer



class FakeGraph:
    """The test's side: views publisher, latched config, latched executor status, recorders."""

    def __init__(self, node, renderer: OrthoRenderer, listen_actions: bool = True):
        self.node = node
        self.renderer = renderer
        self.pub_views = node.create_publisher(Image, "/rvt/virtual_views", RELIABLE)
        self.pub_config = node.create_publisher(String, "/rvt/virtual_views/config", LATCHED)
        self.pub_exec = node.create_publisher(String, "/executor/status", LATCHED)
        self.pub_cmd = node.create_publisher(String, "/rvt/command", RELIABLE)
        self.status = Rec(node, String, "/rvt/status", STATUS_QOS, lambda m: schemas.parse("policy_status", m.data))
        self.actions = self.listen_actions() if listen_actions else None
        self.targets = Rec(node, PoseStamped, "/rvt/target_pose")
        self.heatmaps = Rec(node, Image, "/rvt/heatmaps")
        self.stop = node.create_client(Trigger, "/rvt/stop")
        rng = np.random.default_rng(0)
        ws = renderer.workspace
        pts = ws.lower + rng.random((3000, 3)) * (ws.upper - ws.lower) * np.array([1, 1, 0.3])
        self.views = stack_views(renderer.render(pts.astype(np.float32), rng.random((3000, 3)).astype(np.float32)))

    def listen_actions(self) -> Rec:
        return Rec(self.node, String, "/rvt/action", RELIABLE, lambda m: schemas.parse("keyframe_action", m.data))

    def now(self) -> float:
        return self.node.get_clock().now().nanoseconds * 1e-9

    def publish_config(self, config=None):
        self.pub_config.publish(String(data=json.dumps(config or self.renderer.to_config())))

    def send_views(self, stamp_s: float, image=None, encoding="32FC7"):
        self.pub_views.publish(numpy_to_image(self.views if image is None else image, encoding, sec_to_stamp(stamp_s), "panda_link0"))

    def executor(self, action_id: str, state: str, settled: float | None):
        self.pub_exec.publish(json_msg("executor_status", {
            "id": action_id, "state": state, "reason": "" if state == "succeeded" else "test", "stamp": self.now(),
            "settled_stamp": settled,
        }))

    def command(self, text: str):
        self.pub_cmd.publish(String(data=text))

    def wait_active(self, timeout: float = 120.0) -> dict:
        """The node configured and active, idle (a status from before its configure says idle too)."""
        return wait_for(lambda: next((s for s in self.status.all() if s["state"] == "idle" and s.get("lifecycle") == "active"), None),
                        timeout, what=f"policy_node idle and active; got {[(s['state'], s.get('lifecycle')) for s in self.status.all()]}")

    def ready(self) -> None:
        """The views config and an idle executor published, the node active, every topic matched."""
        self.publish_config()
        self.executor("", "idle", None)
        self.wait_active()
        self.wait_connected()

    def wait_state(self, state: str, since: int = 0, timeout: float = 30.0, what: str = "") -> dict:
        return wait_for(lambda: next((s for s in self.status.all()[since:] if s["state"] == state), None), timeout,
                        what=what or f"/rvt/status {state}; got {[(s['state'], s['reason']) for s in self.status.all()[since:]]}")

    def wait_connected(self):
        wait_for(lambda: self.pub_cmd.get_subscription_count() > 0 and self.pub_views.get_subscription_count() > 0
                 and self.pub_exec.get_subscription_count() > 0, 30, what="policy_node subscriptions")


@pytest.fixture
def graph(launch_node, ros_client):
    def start(listen_actions=True, **params):
        node = launch_node("policy_node", **{"checkpoint": "none", "allow_untrained": True, "capture_service": "none", **params})
        g = FakeGraph(ros_client, OrthoRenderer(Workspace.sim_table(), image_size=CPU_SIZE), listen_actions)
        g.proc = node
        return g
    return start


def test_command_views_action_loop_and_stop(graph):
    g = graph()
    g.ready()
    n = len(g.status.all())
    g.command("stack 2 red blocks")
    wait = g.wait_state("waiting_for_views", n)
    assert wait["command"] == "stack 2 red blocks" and wait["step"] == 0
    t0 = wait["settled_stamp"]
    g.send_views(t0 - 1.0)  # from before the command: never decided on
    time.sleep(1.0)
    assert g.actions.all() == []
    g.send_views(t0 + 0.05)
    a = wait_for(lambda: g.actions.last(), 60, what="/rvt/action")
    schemas.validate("keyframe_action", a)
    assert a["observation_stamp"] == pytest.approx(t0 + 0.05, abs=1e-6)
    assert a["step"] == 0 and a["source"] == "policy" and a["command"] == "stack 2 red blocks"
    assert np.isclose(np.linalg.norm(a["quaternion"]), 1.0, atol=1e-6)
    tgt = wait_for(lambda: g.targets.last(), 10, what="/rvt/target_pose")
    assert tgt.header.frame_id == "panda_link0" and tgt.pose.position.x == pytest.approx(a["position"][0])
    hm = wait_for(lambda: g.heatmaps.last(), 10, what="/rvt/heatmaps")
    assert hm.encoding == "32FC1" and (hm.height, hm.width) == (5 * CPU_SIZE, CPU_SIZE)
    assert np.allclose(decode_image(hm).reshape(5, -1).max(1), 1.0)
    g.wait_state("executing", n)
    states = [s["state"] for s in g.status.all()[n:]]
    assert states.index("waiting_for_views") < states.index("deciding") < states.index("executing")

    # the executor settles at T: the next views must be stamped after T
    n = len(g.status.all())
    settled = g.now()
    g.executor(a["id"], "succeeded", settled)
    w = g.wait_state("waiting_for_views", n)
    assert w["step"] == 1 and w["settled_stamp"] == pytest.approx(settled, abs=1e-6)
    g.send_views(settled - 0.01)
    time.sleep(1.0)
    assert len(g.actions.all()) == 1
    g.send_views(settled + 0.01)
    wait_for(lambda: len(g.actions.all()) == 2, 60, what="the second action")
    a2 = g.actions.last()
    assert a2["step"] == 1 and a2["observation_stamp"] > settled and a2["id"] != a["id"]
    assert g.wait_state("executing", n)["decision_latency_s"] is not None

    n = len(g.status.all())
    assert g.stop.wait_for_service(10)
    res = g.stop.call(Trigger.Request())
    assert res.success
    s = g.wait_state("stopped", n)
    assert "stop" in s["reason"] and s["step"] == 1
    g.executor(a2["id"], "succeeded", g.now())
    g.send_views(g.now() + 0.1)
    time.sleep(1.0)
    assert len(g.actions.all()) == 2  # stopped: no more actions
    assert g.proc.alive()


def test_max_steps_caps_the_episode_below_the_checkpoints(graph):
    """policy_node.max_steps:=1 ends the episode after one keyframe, as `rvt-ros eval --max-steps 1` does."""
    g = graph(max_steps=1)
    g.ready()
    n = len(g.status.all())
    g.command("stack 2 red blocks")
    wait = g.wait_state("waiting_for_views", n)
    assert wait["max_steps"] == 1
    g.send_views(wait["settled_stamp"] + 0.05)
    a = wait_for(lambda: g.actions.last(), 60, what="/rvt/action")
    g.wait_state("executing", n)
    g.executor(a["id"], "succeeded", g.now())
    assert g.wait_state("failed", n)["reason"] == "max_steps: 1 keyframes without success"
    g.send_views(g.now() + 0.1)
    time.sleep(1.0)
    assert len(g.actions.all()) == 1 and g.proc.alive()


def _sim_episode(variation: int, start_s: float) -> String:
    return json_msg("sim_episode", {"task": "open_drawer", "variation": variation, "seed": 7, "description": "open the drawer",
                                    "bodies": [], "success": False, "start_stamp": start_s, "stamp": start_s})


def test_executor_failure_ends_the_loop_a_new_command_starts_over_and_a_reset_stops_it(graph):
    g = graph()
    g.publish_config()
    g.wait_active(STARTUP_S)
    g.wait_connected()
    pub_episode = g.node.create_publisher(String, "/sim/episode", LATCHED)
    wait_for(lambda: pub_episode.get_subscription_count() > 0, 30, what="policy_node on /sim/episode")
    pub_episode.publish(_sim_episode(0, g.now()))
    wait_for(lambda: g.status.last()["episode_start_stamp"] is not None, 30, what="the first scene heard")
    g.command("open the drawer")
    t0 = g.wait_state("waiting_for_views")["settled_stamp"]
    g.send_views(t0 + 0.01)
    a = wait_for(lambda: g.actions.last(), 60, what="/rvt/action")
    n = len(g.status.all())
    g.executor(a["id"], "failed", None)
    f = g.wait_state("failed", n)
    assert f["reason"].startswith("executor failed")
    n = len(g.status.all())
    g.command("open the drawer again")
    assert g.wait_state("waiting_for_views", n)["command"] == "open the drawer again"

    # a reset whose start is ahead of the node's clock (a clock that lags the sim's): it stops the
    # running loop, leaves the node idle on the new scene, and later views must follow its start
    reset_s = g.now() + 5.0
    n = len(g.status.all())
    pub_episode.publish(_sim_episode(1, reset_s))
    assert "reset" in g.wait_state("stopped", n)["reason"]
    idle = g.wait_state("idle", n)
    assert idle["episode_start_stamp"] == pytest.approx(reset_s) and idle["command"] == "" and idle["step"] == 0
    n = len(g.status.all())
    g.command("open the middle drawer")
    assert g.wait_state("waiting_for_views", n)["settled_stamp"] == pytest.approx(reset_s)
    g.send_views(reset_s - 1.0)  # after the command by the node's clock, but from the old scene
    time.sleep(1.0)
    assert len(g.actions.all()) == 1
    g.send_views(reset_s + 0.01)
    wait_for(lambda: len(g.actions.all()) == 2, 60, what="the action on the new scene")
    assert g.actions.last()["observation_stamp"] == pytest.approx(reset_s + 0.01, abs=1e-6)


def test_no_action_is_sent_before_an_executor_subscribes(graph):
    # A reliable message published before DDS matched a subscription is lost: the policy waits.
    g = graph(listen_actions=False)
    g.publish_config()
    g.wait_active(STARTUP_S)
    g.wait_connected()
    g.command("open the drawer")
    t0 = g.wait_state("waiting_for_views")["settled_stamp"]
    g.send_views(t0 + 0.01)
    w = wait_for(lambda: next((s for s in g.status.all() if "no executor subscribed" in s["reason"]), None), 30,
                 what="a status that says no executor listens")
    assert w["state"] == "waiting_for_views" and w["step"] == 0
    g.actions = g.listen_actions()
    wait_for(lambda: g.node.count_publishers("/rvt/action") > 0 and g.actions.sub.get_publisher_count() > 0, 30,
             what="/rvt/action matched")
    g.send_views(t0 + 0.02)
    a = wait_for(lambda: g.actions.last(), 60, what="/rvt/action once an executor listens")
    assert a["step"] == 0 and a["observation_stamp"] == pytest.approx(t0 + 0.02, abs=1e-6)


def test_malformed_commands_and_views_are_rejected_and_the_node_stays_up(graph):
    g = graph()
    g.publish_config()
    g.wait_active(STARTUP_S)
    g.wait_connected()
    for bad, why in (("   ", "empty"), ("x" * 5000, "too long"), ("stack\x1b[31mblocks", "non-printable")):
        n = len(g.status.all())
        g.command(bad)
        s = wait_for(lambda: next((s for s in g.status.all()[n:] if "rejected command" in s["reason"]), None), 20,
                     what=f"rejection of a {why} command")
        assert why in s["reason"] and s["state"] == "idle"
    assert g.proc.alive()
    n = len(g.status.all())
    g.command("stack 2 red blocks")
    t0 = g.wait_state("waiting_for_views", n)["settled_stamp"]
    g.send_views(t0 + 0.01, image=g.views[:, :, :3].copy(), encoding="32FC3")  # wrong channel count
    s = wait_for(lambda: next((s for s in g.status.all()[n:] if "rejected views" in s["reason"]), None), 20, what="views rejection")
    assert "32FC7" in s["reason"] and s["state"] == "waiting_for_views"
    g.send_views(t0 + 0.02, image=g.views[: 4 * CPU_SIZE])  # four views, not five
    wait_for(lambda: sum("rejected views" in s["reason"] for s in g.status.all()[n:]) >= 2, 20, what="second views rejection")
    assert g.actions.all() == [] and g.proc.alive()
    g.send_views(t0 + 0.03)  # good views still work after the bad ones
    a = wait_for(lambda: g.actions.last(), 60, what="/rvt/action after rejected views")
    assert a["observation_stamp"] == pytest.approx(t0 + 0.03, abs=1e-6)


def test_views_with_another_renderer_config_are_refused(graph):
    g = graph()
    other = OrthoRenderer(Workspace.sim_table(), image_size=220).to_config()
    g.publish_config(other)
    g.wait_active(STARTUP_S)
    g.wait_connected()
    n = len(g.status.all())
    g.command("stack 2 red blocks")
    t0 = g.wait_state("waiting_for_views", n)["settled_stamp"]
    g.send_views(t0 + 0.01)
    f = g.wait_state("failed", n)
    assert "views refused" in f["reason"] and "image_size: expected 110, got 220" in f["reason"]
    assert g.actions.all() == [] and g.proc.alive()


def test_realtime_priority_decides_under_sched_fifo_where_allowed_and_warns_where_not(graph):
    from rvt_ros.core.realtime import fifo_allowed

    g = graph(realtime_priority=10)
    g.ready()
    allowed = fifo_allowed(10) is None  # the node runs as this user
    assert g.status.last()["realtime_priority"] == (10 if allowed else None)
    if allowed:  # the warm-up made torch's worker threads under it (one per core: some, on more than one core)
        line = wait_for(lambda: re.search(r"decisions under SCHED_FIFO 10 \((\d+) worker", g.proc.log()), 10, what="the log line")
        assert int(line.group(1)) >= (1 if torch.get_num_threads() > 1 else 0), line.group(0)
    else:
        assert "deciding under the normal scheduler" in g.proc.log()
    n = len(g.status.all())
    g.command("stack 2 red blocks")
    t0 = g.wait_state("waiting_for_views", n)["settled_stamp"]
    g.send_views(t0 + 0.05)
    a = wait_for(lambda: g.actions.last(), 60, what="/rvt/action")
    assert a["step"] == 0 and g.proc.alive()


def test_missing_checkpoint_is_an_error_status_and_never_acts(launch_node, ros_client, tmp_path):
    node = launch_node("policy_node", checkpoint=str(tmp_path / "nope"), capture_service="none")
    g = FakeGraph(ros_client, OrthoRenderer(Workspace.sim_table(), image_size=CPU_SIZE))
    s = g.wait_state("error", timeout=STARTUP_S)
    assert "nope" in s["reason"] and s["checkpoint"].endswith("nope")
    g.wait_connected()
    n = len(g.status.all())
    g.command("stack 2 red blocks")
    r = g.wait_state("error", n)
    assert "command refused" in r["reason"]
    g.send_views(g.now() + 0.1)
    time.sleep(1.0)
    assert g.actions.all() == [] and node.alive()


def test_no_checkpoint_and_no_allow_untrained_is_an_error(launch_node, ros_client):
    node = launch_node("policy_node", checkpoint="none", capture_service="none")
    g = FakeGraph(ros_client, OrthoRenderer(Workspace.sim_table(), image_size=CPU_SIZE))
    s = g.wait_state("error", timeout=STARTUP_S)
    assert "allow_untrained" in s["reason"]
    assert node.alive()


@pytest.mark.slow
def test_untrained_policy_in_the_full_graph(ros_domain, ros_client, tmp_path):
    """The policy_untrained profile: sim + camera + fusion + executor + policy, real processes."""
    from rvt_ros.ros.launcher import Launcher

    g = FakeGraph(ros_client, OrthoRenderer(Workspace.sim_table(), image_size=CPU_SIZE))
    execs = Rec(ros_client, String, "/executor/status", STATUS_QOS, lambda m: schemas.parse("executor_status", m.data))
    overrides = ["camera_node.cameras:=[front, wrist]", "fusion_node.cameras:=[front, wrist]", "camera_node.width:=64", "camera_node.height:=64"]
    with Launcher("policy_untrained", overrides=overrides, domain_id=ros_domain, log_dir=tmp_path, output="log"):
        g.wait_active(STARTUP_S)
        wait_for(lambda: g.pub_cmd.get_subscription_count() > 0, 30, what="policy_node subscribed")
        n = len(g.status.all())
        g.command("stack 2 red blocks")
        start = g.wait_state("waiting_for_views", n, timeout=60)["settled_stamp"]
        a = wait_for(lambda: g.actions.last(), 120, what="/rvt/action from live views")
        schemas.validate("keyframe_action", a)
        assert a["observation_stamp"] > start and a["step"] == 0
        # /rvt/status says what decided it and where the wait went: the capture was asked for within it
        st = wait_for(lambda: next((s for s in g.status.all()[n:] if s["action_id"] == a["id"] and s["timings"]), None), 30,
                      what="/rvt/status with the decision's timings")
        assert st["precision"] == "fp32" and st["torch_threads"] >= 1 and st["cpu_capability"] in ("AVX2", "AVX512"), st
        assert 0 <= st["timings"]["capture_request_s"] <= st["timings"]["wait_views_s"], st["timings"]
        # the executor takes it (succeeds or refuses the random pose); the loop follows its result
        done = wait_for(lambda: next((e for e in execs.all() if e["id"] == a["id"] and e["state"] in ("succeeded", "failed")), None),
                        120, what="the executor's result")
        if done["state"] == "succeeded":
            a2 = wait_for(lambda: next((x for x in g.actions.all() if x["step"] == 1), None), 120, what="the second action")
            assert a2["observation_stamp"] > done["settled_stamp"]
            assert g.stop.call(Trigger.Request()).success
            g.wait_state("stopped", n, timeout=30)
        else:
            f = g.wait_state("failed", n, timeout=30)
            assert f["reason"].startswith("executor failed")


def test_a_new_command_preempts_the_running_episode_and_a_refused_one_does_not(graph):
    g = graph()
    g.ready()
    n = len(g.status.all())
    g.command("stack 2 red blocks")
    g.wait_state("waiting_for_views", n)
    t0 = g.wait_state("waiting_for_views", n)["settled_stamp"]
    g.send_views(t0 + 0.05)
    first = wait_for(lambda: g.actions.last(), 60, what="the first episode's action")
    g.wait_state("executing", n)
    g.executor(first["id"], "executing", None)  # the arm is moving for it
    m = len(g.status.all())
    g.command("   ")  # refused: the running episode goes on
    refused = wait_for(lambda: next((s for s in g.status.all()[m:] if "rejected command" in s["reason"]), None), 20, what="rejection")
    assert refused["state"] == "executing" and refused["command"] == "stack 2 red blocks"
    m = len(g.status.all())
    g.command("stack 2 blue blocks")
    ended = g.wait_state("stopped", m)
    assert ended["command"] == "stack 2 red blocks" and ended["reason"] == "preempted by command 'stack 2 blue blocks'"
    new = g.wait_state("waiting_for_views", m)
    assert new["command"] == "stack 2 blue blocks" and new["step"] == 0
    g.send_views(g.now() + 0.05)
    time.sleep(1.0)
    assert g.actions.last()["id"] == first["id"]  # no decision while the preempted action still moves the arm
    g.executor(first["id"], "stopped", None)  # the executor stopped it
    g.send_views(g.now() + 0.1)
    second = wait_for(lambda: g.actions.last() if g.actions.last()["id"] != first["id"] else None, 60, what="the new episode's action")
    assert second["command"] == "stack 2 blue blocks" and second["step"] == 0
    assert g.proc.alive()


def test_commands_the_checkpoint_cannot_ground_in_the_scene_are_refused_and_nothing_moves(graph, ros_client):
    """The shipped checkpoint's language record (rvt_ros.policy.grounding) in a turn_tap scene the world describes."""
    from rvt_ros.learning.evaluate.grounding import Scenes

    scenes = Scenes(100_000)
    episode = {**scenes.episode("turn_tap", 1), "success": False, "stamp": 0.0, "start_stamp": 0.0}
    scenes.close()
    pub_episode = ros_client.create_publisher(String, "/sim/episode", LATCHED)
    pub_episode.publish(json_msg("sim_episode", episode))
    from rvt_ros.policy.shipped import default_checkpoint

    g = graph(checkpoint=str(default_checkpoint()[0]), allow_untrained=False)
    g.publish_config()
    g.executor("", "idle", None)
    g.wait_active(STARTUP_S)
    g.wait_connected()
    wait_for(lambda: pub_episode.get_subscription_count() > 0, 30, what="policy_node on /sim/episode")
    time.sleep(1.0)  # the latched episode delivered
    for text, why in (("make me a sandwich", "matches no task this policy was trained on"),
                      ("open the left drawer", "the scene has no cabinet"),
                      ("turn the left tap clockwise and the purple one too", "no purple object"),
                      ("a" * 300, "too long")):
        n = len(g.status.all())
        g.command(text)
        s = wait_for(lambda: next((s for s in g.status.all()[n:] if "refused" in s["reason"] or "rejected" in s["reason"]), None), 20,
                     what=f"refusal of {text[:40]!r}")
        assert why in s["reason"] and s["state"] == "idle", s
    assert g.actions.all() == [] and g.proc.alive()
    n = len(g.status.all())
    g.command("wind the left tap clockwise")  # a held-out test wording: taken, acted on as the trained command
    s = g.wait_state("waiting_for_views", n)
    assert s["command"] == "wind the left tap clockwise" and not any("refused" in x["reason"] for x in g.status.all()[n:])
    assert s["acted_on"] == "turn the left tap clockwise"
