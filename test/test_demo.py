"""`rvt-ros demo` (what `make demo` runs): the sim_demo graph as real processes, one language
command, pictures and a summary. With the shipped checkpoint (checkpoints/) the default episode
succeeds; with --allow-untrained the episode is expected to fail, and the tests check that the
failure is reported with its reason and that every picture is still written."""
import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from PIL import Image

from rvt_ros.policy.shipped import default_checkpoint
from rvt_ros.ros.launcher import Profile


def run_demo(ros_env, out, *extra, timeout=900, command=("-m", "rvt_ros.cli", "demo")):
    return subprocess.run([sys.executable, *command, "--out", str(out), *extra], env=ros_env, capture_output=True, text=True,
                          timeout=timeout)


def test_demo_without_a_checkpoint_refuses_unless_allowed(ros_env, tmp_path):
    result = run_demo(ros_env, tmp_path / "demo", "--checkpoint", str(tmp_path / "nothing"), timeout=120)
    assert result.returncode == 2
    assert "no config.json" in result.stdout


@pytest.mark.slow
@pytest.mark.ci
def test_demo_with_the_shipped_checkpoint_succeeds_and_its_heatmaps_peak_at_the_keyframes(ros_env, tmp_path):
    checkpoint, _ = default_checkpoint()
    assert checkpoint is not None, "no checkpoint ships under checkpoints/"
    out = tmp_path / "demo"
    result = run_demo(ros_env, out)  # the documented defaults: task, variation, seed, shipped model
    log = result.stdout + result.stderr
    assert result.returncode == 0, log
    summary = json.loads((out / "summary.json").read_text())
    assert summary["success"] and not summary["untrained"] and summary["checkpoint"] == str(checkpoint)
    scene = Profile.load("sim_demo").nodes[0].parameters
    assert (summary["task"], summary["variation"], summary["seed"]) == (scene["task"], scene["variation"], scene["seed"])
    assert "SUCCEEDED" in result.stdout and summary["node_deaths"] == {}
    assert summary["actions"] >= 2 and all(v is not None and v > 0 for v in summary["decision_latency_s"])
    # RVT working: the translation heatmaps peak where the predicted keyframe projects. A view can
    # be ambiguous along its depth-free axis (a tap seen from the front), so not every view must agree.
    near = []
    for step in summary["step_details"]:
        off_px = np.linalg.norm(np.array(step["heatmap_peak_px"]) - np.array(step["keyframe_px"]), axis=1)
        assert (off_px <= 3.0).sum() >= 1, (step["step"], off_px)
        near += list(off_px <= 3.0)
    assert np.mean(near) >= 0.5, near
    assert Image.open(out / "episode.gif").n_frames >= 2


@pytest.mark.slow
@pytest.mark.ci
def test_demo_untrained_writes_pictures_summary_and_the_reason(ros_env, tmp_path):
    out = tmp_path / "demo"
    result = run_demo(ros_env, out, "--untrained", "--task", "push_buttons", "--variation", "0", "--seed", "3")
    log = result.stdout + result.stderr
    summary = json.loads((out / "summary.json").read_text())
    assert "UNTRAINED" in result.stdout, log
    assert summary["untrained"] and summary["checkpoint"] == "untrained"
    assert summary["task"] == "push_buttons" and summary["seed"] == 3 and summary["command"] == "push the red button"
    # the exit code follows the episode; a failure names its reason
    assert result.returncode == (0 if summary["success"] else 1), log
    if not summary["success"]:
        assert summary["reason"] and summary["reason"] in result.stdout
        assert summary["state"] in ("failed", "stopped")
    # at least one decision, with its latency, views, heatmaps and the projected keyframe
    assert summary["actions"] >= 1 and len(summary["decision_latency_s"]) == summary["actions"]
    assert all(v is None or v > 0 for v in summary["decision_latency_s"])
    first = summary["step_details"][0]
    assert first["views"] and first["heatmaps"] and len(first["keyframe_px"]) == 5
    png = np.asarray(Image.open(first["png"]))
    assert png.shape[0] > 300 and png.shape[1] > 1000 and png[..., :3].std() > 20
    gif = Image.open(out / "episode.gif")
    assert gif.n_frames >= 2 and gif.size == (256, 256)
    sheet = np.asarray(Image.open(out / "frame_set.png"))
    assert sheet.shape[1] > 1000 and sheet[..., :3].std() > 20
    assert summary["node_deaths"] == {} and all(v == 0 for v in summary["restarts"].values())


@pytest.mark.slow
def test_killing_the_policy_mid_episode_holds_the_arm_and_reports_why(ros_env, tmp_path):
    out = tmp_path / "demo"
    result = run_demo(ros_env, out, "--untrained", command=(str(Path(__file__).with_name("demo_with_fault.py")), "policy_node"))
    log = result.stdout + result.stderr
    assert result.returncode == 1, log
    summary = json.loads((out / "summary.json").read_text())
    assert "policy_node" in summary["node_deaths"] and summary["node_deaths"]["policy_node"][-1] == -9, summary
    # the launcher respawned it, and the new policy came up ready
    assert summary["restarts"]["policy_node"] == 1
    assert "respawned it and it is ready for a new command" in summary["reason"], log
    # the executor held still: no action after the death, the arm at rest
    assert summary["actions_after_node_death"] == 0
    assert summary["arm_speed_after_node_death_rad_s"] is not None and summary["arm_speed_after_node_death_rad_s"] < 1e-3
    assert "died" in result.stdout and summary["reason"] in result.stdout


@pytest.mark.slow
@pytest.mark.ci
@pytest.mark.timeout(600)
def test_launching_sim_demo_and_saying_its_command_moves_the_arm_with_the_shipped_checkpoint(ros_env, ros_client, tmp_path):
    """README's first ROS commands, as written: `rvt-ros launch sim_demo`, then `rvt-ros say "..."`.
    No checkpoint is named: policy_node and fusion_node find the shipped one, and the arm moves."""
    import signal

    from conftest import Rec, wait_for
    from std_msgs.msg import String

    from rvt_ros.core import schemas, topics
    from rvt_ros.ros.qos import latched

    statuses = Rec(ros_client, String, topics.POLICY_STATUS, latched(100), lambda m: schemas.parse("policy_status", m.data))
    executor = Rec(ros_client, String, topics.EXECUTOR_STATUS, latched(100), lambda m: json.loads(m.data))
    log = open(tmp_path / "launch.log", "w")
    launch = subprocess.Popen([sys.executable, "-m", "rvt_ros.cli", "launch", "sim_demo"], env=ros_env, stdout=log,
                              stderr=subprocess.STDOUT, start_new_session=True)
    try:
        idle = wait_for(lambda: next((s for s in statuses.all() if s["state"] == "idle" and s.get("lifecycle") == "active"), None), 300,
                        what=f"policy_node idle; {(tmp_path / 'launch.log').read_text()[-3000:]}")
        checkpoint, _ = default_checkpoint()
        assert idle["checkpoint"] == str(checkpoint)
        said = subprocess.run([sys.executable, "-m", "rvt_ros.cli", "say", "turn the left tap clockwise"], env=ros_env,
                              capture_output=True, text=True, timeout=120)
        assert said.returncode == 0, said.stdout + said.stderr
        moved = wait_for(lambda: next((s for s in executor.all() if s["state"] == "succeeded" and s.get("id")), None), 300,
                         what="an action executed")
        assert any(s["command"] == "turn the left tap clockwise" and s["state"] == "executing" for s in statuses.all()), moved
        fusion_log = (tmp_path / "launch.log").read_text()
        assert "renderer and cameras from checkpoint" in fusion_log
    finally:
        os.killpg(launch.pid, signal.SIGINT)
        launch.wait(timeout=60)
