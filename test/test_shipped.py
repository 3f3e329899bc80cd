"""The shipped checkpoint: where a node finds it when none is named (rvt_ros.policy.shipped), and
that it loads, matches its training config and decides. No test reads a score of it."""
from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pytest
from conftest import NodeProcess, wait_for

from rvt_ros.policy import shipped
from rvt_ros.policy.shipped import CHECKPOINT_ENV, NO_CHECKPOINT, SHIPPED_NAME, default_checkpoint, resolve_checkpoint

SOURCE = Path(__file__).resolve().parents[1] / "checkpoints" / SHIPPED_NAME


def fake_checkpoint(folder: Path) -> Path:
    folder.mkdir(parents=True)
    (folder / "config.json").write_text("{}")
    return folder


@pytest.fixture
def no_install(monkeypatch, tmp_path):
    """Neither $RVT_ROS_CHECKPOINT nor an installed copy: this Python's prefix and AMENT_PREFIX_PATH empty."""
    monkeypatch.delenv(CHECKPOINT_ENV, raising=False)
    monkeypatch.setattr(sys, "prefix", str(tmp_path / "prefix"))
    monkeypatch.setenv("AMENT_PREFIX_PATH", "")


def test_lookup_order_environment_then_install_prefixes_then_the_source_tree(no_install, monkeypatch, tmp_path):
    assert default_checkpoint() == (SOURCE, "the source tree")
    colcon = fake_checkpoint(tmp_path / "ws" / "install" / "rvt_ros" / "share" / "rvt_ros" / "checkpoints" / SHIPPED_NAME)
    monkeypatch.setenv("AMENT_PREFIX_PATH", str(tmp_path / "ws" / "install" / "rvt_ros"))
    assert default_checkpoint() == (colcon, "installed with the package")
    pip = fake_checkpoint(tmp_path / "prefix" / "share" / "rvt_ros" / "checkpoints" / SHIPPED_NAME)
    assert default_checkpoint() == (pip, "installed with the package")  # this Python's prefix first
    mine = fake_checkpoint(tmp_path / "mine")
    monkeypatch.setenv(CHECKPOINT_ENV, str(mine))
    assert default_checkpoint() == (mine, f"${CHECKPOINT_ENV}")


def test_a_named_setting_wins_and_none_means_none(no_install, monkeypatch, tmp_path):
    assert resolve_checkpoint("runs/x") == (Path("runs/x"), "given")
    assert resolve_checkpoint(NO_CHECKPOINT) == (None, "none asked for")
    assert resolve_checkpoint("") == resolve_checkpoint(None) == (SOURCE, "the source tree")


def test_an_environment_variable_without_a_checkpoint_is_an_error_and_nothing_found_says_where_it_looked(no_install, monkeypatch, tmp_path):
    monkeypatch.setenv(CHECKPOINT_ENV, str(tmp_path / "empty"))
    with pytest.raises(ValueError, match="no config.json"):
        default_checkpoint()
    monkeypatch.delenv(CHECKPOINT_ENV)
    monkeypatch.setattr(shipped, "__file__", str(tmp_path / "elsewhere" / "rvt_ros" / "policy" / "shipped.py"))
    path, why = default_checkpoint()
    assert path is None and CHECKPOINT_ENV in why and "share/rvt_ros/checkpoints" in why


def test_the_shipped_checkpoint_loads_matches_its_training_config_and_decides(one_torch_thread):
    from rvt_ros.episode.sim_env import SimEnvConfig, make_env
    from rvt_ros.learning.train import TrainConfig
    from rvt_ros.perception.render import OrthoRenderer
    from rvt_ros.policy.agent import Agent
    from rvt_ros.policy.checkpoint import consistency_errors, read_config

    config = read_config(SOURCE)
    assert consistency_errors(config) == []
    train = TrainConfig.load(str(SOURCE / "train_config.yaml"))
    built, saved = train.model_config.to_dict(), dict(config["model"]["config"])
    assert {k: v for k, v in built.items() if not k.startswith("workspace")} == {k: v for k, v in saved.items() if not k.startswith("workspace")}
    renderer = OrthoRenderer.from_config(config["renderer"])
    assert renderer.workspace == train.workspace  # the recipe builds this model, on this cube
    agent = Agent.from_checkpoint(SOURCE, test_time_shifts=1)
    env = make_env("open_drawer", 0, 100000, SimEnvConfig(cameras=tuple(config["cameras"]), workspace=renderer.workspace))
    try:
        obs = env.observe()
        action = agent.act(obs.points, obs.colors, "open the top drawer", agent.proprio.build(True, obs.fingers_m, 0))
    finally:
        env.close()
    assert renderer.workspace.contains(np.asarray(action.position)[None])[0]
    assert np.isfinite(action.quaternion).all() and abs(np.linalg.norm(action.quaternion) - 1) < 1e-5


def test_the_shipped_checkpoint_decides_in_bf16_only_where_the_cpu_runs_it_natively():
    from rvt_ros.policy.agent import Agent
    from rvt_ros.policy.checkpoint import read_config
    from rvt_ros.policy.precision import native_bf16

    assert read_config(SOURCE)["inference"]["precision"] == "auto"  # E043, E044
    native = "bf16" if native_bf16("cpu") else "fp32"
    # what the agent runs (policy_node reports it on /rvt/status): the checkpoint's, the caller's, fp32 untrained
    assert Agent.load(SOURCE).precision == native
    assert Agent.load(SOURCE, "fp32").precision == "fp32"
    assert Agent.load(None).precision == "fp32"


def test_policy_node_without_a_checkpoint_parameter_uses_the_environment_variables(ros_env, ros_client, tmp_path):
    from std_msgs.msg import String

    from rvt_ros.core import schemas, topics
    from rvt_ros.policy.agent import Agent
    from rvt_ros.policy.checkpoint import save_checkpoint
    from rvt_ros.ros.qos import LATCHED

    agent = Agent.untrained("cpu", seed=0)
    folder = save_checkpoint(tmp_path / "mine", agent.model, agent.checkpoint_config(cameras=["front"], preset="cpu", training={}))
    statuses = []
    ros_client.create_subscription(String, topics.POLICY_STATUS, lambda m: statuses.append(schemas.parse("policy_status", m.data)), LATCHED)
    node = NodeProcess("policy_node", {**ros_env, CHECKPOINT_ENV: str(folder)}, {"capture_service": "none"}, tmp_path)
    try:
        status = wait_for(lambda: next((s for s in statuses if s.get("lifecycle") == "active"), None), 120, what="/rvt/status, active")
        assert status["state"] == "idle" and status["checkpoint"] == str(folder.resolve()), status
        # what decides, as this machine runs it: the untrained checkpoint says no precision (fp32)
        assert status["precision"] == "fp32" and status["torch_threads"] >= 1, status
        assert f"${CHECKPOINT_ENV}" in node.log()
    finally:
        node.stop()
