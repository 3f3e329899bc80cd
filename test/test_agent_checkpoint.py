"""Checkpoints: safetensors + config.json round trip, and clear errors for missing/mismatched ones."""
import json

import numpy as np
import pytest
import torch

from rvt_ros.core.workspace import Workspace
from rvt_ros.perception.render import OrthoRenderer
from rvt_ros.policy.agent import Agent
from rvt_ros.policy.checkpoint import CheckpointError, load_checkpoint, make_config, save_checkpoint
from rvt_ros.policy.mvt import MVT, MVTConfig
from rvt_ros.policy.precision import native_bf16
from rvt_ros.policy.proprio import ProprioSpec, make_proprio
from rvt_ros.policy.text import MiniLMEncoder

CAMERAS = ["front", "left_shoulder", "right_shoulder", "wrist"]


@pytest.fixture(scope="module")
def encoder():
    return MiniLMEncoder()


@pytest.fixture(scope="module")
def agent(encoder):
    return Agent.untrained("cpu", text_encoder=encoder, max_steps=20, seed=3)


def test_round_trip(tmp_path, agent, encoder):
    folder = save_checkpoint(tmp_path / "ckpt", agent.model, agent.checkpoint_config(CAMERAS, preset="cpu", training={"step": 7}))
    assert (folder / "model.safetensors").is_file() and (folder / "config.json").is_file()
    config = json.loads((folder / "config.json").read_text())
    assert config["renderer"] == agent.renderer.to_config()
    assert config["cameras"] == CAMERAS and config["max_steps"] == 20
    assert config["text_encoder"]["name"] == "minilm" and config["model"]["preset"] == "cpu"

    ckpt = load_checkpoint(folder)
    assert ckpt.model_config == agent.model.config and ckpt.max_steps == 20 and ckpt.metadata == {"step": 7}
    for k, v in agent.model.state_dict().items():
        assert torch.equal(v, ckpt.model.state_dict()[k])
    assert ckpt.views_config_differences(agent.renderer.to_config()) == []
    other = OrthoRenderer(Workspace(center=(0.5, 0, 0.3), size=0.6), image_size=110).to_config()
    assert ckpt.views_config_differences(other)

    loaded = Agent.from_checkpoint(folder, text_encoder=encoder)
    views = agent.renderer.render(*[torch.rand(500, 3) * 0.5 + 0.3, torch.rand(500, 3)])
    proprio = make_proprio(True, [0.04, 0.04], 0, 20)
    a, b = agent.act_views(views, "push the button", proprio), loaded.act_views(views, "push the button", proprio)
    np.testing.assert_allclose(a.position, b.position)
    np.testing.assert_array_equal(a.rotation_bins, b.rotation_bins)
    assert loaded.max_steps == 20


def test_missing_checkpoint_is_a_clear_error(tmp_path):
    with pytest.raises(CheckpointError, match="does not exist"):
        load_checkpoint(tmp_path / "nope")
    (tmp_path / "empty").mkdir()
    with pytest.raises(CheckpointError, match="config.json"):
        load_checkpoint(tmp_path / "empty")


def test_mismatched_weights_are_a_clear_error(tmp_path, agent):
    folder = save_checkpoint(tmp_path / "ckpt", agent.model, agent.checkpoint_config(CAMERAS))
    config = json.loads((folder / "config.json").read_text())
    # weights from a model with another width
    config["model"]["config"]["attention_dim"] = 64
    (folder / "config.json").write_text(json.dumps(config))
    with pytest.raises(CheckpointError, match="do not match"):
        load_checkpoint(folder)
    (folder / "model.safetensors").write_bytes(b"garbage")
    config["model"]["config"]["attention_dim"] = 128
    (folder / "config.json").write_text(json.dumps(config))
    with pytest.raises(CheckpointError, match="cannot read"):
        load_checkpoint(folder)
    (folder / "model.safetensors").unlink()
    with pytest.raises(CheckpointError, match="model.safetensors"):
        load_checkpoint(folder)


def test_inconsistent_config_is_a_clear_error(tmp_path, agent):
    folder = save_checkpoint(tmp_path / "ckpt", agent.model, agent.checkpoint_config(CAMERAS))
    good = json.loads((folder / "config.json").read_text())
    cases = [
        (lambda c: c.pop("renderer"), "missing key 'renderer'"),
        (lambda c: c["renderer"].update(image_size=220), "image_size"),
        (lambda c: c["text_encoder"].update(token_dim=512), "token_dim"),
        (lambda c: c.update(max_steps=99), "max_steps"),
        (lambda c: c["renderer"]["workspace"].update(size=1.0), "workspace"),
        (lambda c: c.update(inference={"test_time_shifts": 0}), "test_time_shifts"),
        (lambda c: c.update(inference={"test_time_shifts": "3"}), "test_time_shifts"),
        (lambda c: c.update(inference={"precision": "fp16"}), "inference precision must be one of auto, fp32, bf16"),
    ]
    for mutate, message in cases:
        config = json.loads(json.dumps(good))
        mutate(config)
        (folder / "config.json").write_text(json.dumps(config))
        with pytest.raises(CheckpointError, match=message):
            load_checkpoint(folder)
    (folder / "config.json").write_text("{not json")
    with pytest.raises(CheckpointError, match="JSON"):
        load_checkpoint(folder)


def test_save_refuses_a_config_of_another_model(tmp_path, agent):
    config = agent.checkpoint_config(CAMERAS)
    small = MVT(MVTConfig.from_dict({**agent.model.config.to_dict(), "joint_layers": 1}))
    with pytest.raises(CheckpointError, match="does not describe"):
        save_checkpoint(tmp_path / "x", small, config)
    bad = make_config(agent.model.config, agent.renderer.to_config(), {"name": "minilm", "token_dim": 512, "max_tokens": 77}, ProprioSpec(), CAMERAS)
    with pytest.raises(CheckpointError, match="token_dim"):
        save_checkpoint(tmp_path / "y", agent.model, bad)


def test_the_checkpoint_says_how_many_shifted_copies_to_decide_from(tmp_path, agent, encoder):
    folder = save_checkpoint(tmp_path / "ckpt", agent.model, agent.checkpoint_config(CAMERAS))
    assert load_checkpoint(folder).test_time_shifts == 1  # no inference section
    assert len(Agent.from_checkpoint(folder, text_encoder=encoder).shift_moves) == 1
    config = json.loads((folder / "config.json").read_text())
    (folder / "config.json").write_text(json.dumps({**config, "inference": {"test_time_shifts": 3}}))
    assert len(Agent.from_checkpoint(folder, text_encoder=encoder).shift_moves) == 3
    assert len(Agent.from_checkpoint(folder, text_encoder=encoder, test_time_shifts=1).shift_moves) == 1


def test_the_checkpoint_says_which_precision_to_decide_in(tmp_path, agent, encoder):
    folder = save_checkpoint(tmp_path / "ckpt", agent.model, agent.checkpoint_config(CAMERAS))
    assert Agent.from_checkpoint(folder, text_encoder=encoder).precision == "fp32"  # no inference section
    config = json.loads((folder / "config.json").read_text())
    (folder / "config.json").write_text(json.dumps({**config, "inference": {"test_time_shifts": 1, "precision": "auto"}}))
    assert load_checkpoint(folder).precision == "auto"
    native = "bf16" if native_bf16("cpu") else "fp32"
    assert Agent.from_checkpoint(folder, text_encoder=encoder).precision == native  # resolved for this CPU
    assert Agent.from_checkpoint(folder, text_encoder=encoder, precision="fp32").precision == "fp32"  # the caller's wins
    assert Agent.load(None, "auto").precision == native and Agent.load(None).precision == "fp32"
    with pytest.raises(ValueError, match="precision"):
        Agent.from_checkpoint(folder, text_encoder=encoder, precision="fp16")
