"""Agent: point cloud / views + command + proprio -> KeyframeAction, with an untrained cpu model."""
import numpy as np
import pytest
import torch

from rvt_ros.core.workspace import Workspace
from rvt_ros.perception.render import OrthoRenderer
from rvt_ros.policy.agent import Agent, KeyframeAction, output_to_action
from rvt_ros.policy.checkpoint import CheckpointError
from rvt_ros.policy.mvt import MVTOutput
from rvt_ros.policy.proprio import make_proprio
from rvt_ros.policy.rotation import bins_to_quat
from rvt_ros.policy.text import MiniLMEncoder, TextEncoderError


@pytest.fixture(scope="module")
def encoder():
    return MiniLMEncoder()


@pytest.fixture(scope="module")
def agent(encoder):
    return Agent.untrained("cpu", text_encoder=encoder)


def cloud(ws: Workspace, n=4000, seed=0):
    rng = np.random.default_rng(seed)
    points = ws.lower + rng.uniform(0, ws.size, (n, 3))
    points[:, 2] = ws.lower[2] + 0.02 + rng.uniform(0, 0.1, n)  # a "table" layer
    return points.astype(np.float32), rng.uniform(0, 1, (n, 3)).astype(np.float32)


def test_act_returns_a_valid_keyframe(agent):
    ws = agent.renderer.workspace
    points, colors = cloud(ws)
    proprio = make_proprio(True, [0.04, 0.04], 0, agent.max_steps)
    a = agent.act(points, colors, "open the top drawer", proprio)
    assert isinstance(a, KeyframeAction)
    assert a.position.shape == (3,) and ws.contains(a.position[None])[0]
    assert a.quaternion.shape == (4,) and abs(np.linalg.norm(a.quaternion) - 1) < 1e-6
    assert isinstance(a.gripper_open, bool) and isinstance(a.ignore_collisions, bool)
    assert 0 < a.confidence <= 1
    d = a.to_dict()
    assert set(d) == {"position", "quaternion", "gripper_open", "ignore_collisions", "confidence"}
    # act == render + act_views, deterministic in eval mode
    views = agent.renderer.render(points, colors)
    b = agent.act_views(views, "open the top drawer", proprio)
    np.testing.assert_allclose(a.position, b.position, atol=1e-6)
    np.testing.assert_array_equal(a.rotation_bins, b.rotation_bins)
    assert agent.last_output.heatmaps.shape == (1, 5, 110, 110)


def test_bf16_agent_runs(encoder):
    agent = Agent.untrained("cpu", text_encoder=encoder, precision="bf16")
    points, colors = cloud(agent.renderer.workspace)
    a = agent.act(points, colors, "push the button", make_proprio(False, [0, 0], 3, 25))
    assert agent.renderer.workspace.contains(a.position[None])[0]


def test_bad_inputs(agent):
    views = torch.zeros(5, 7, 110, 110)
    proprio = make_proprio(True, [0.04, 0.04], 0, 25)
    with pytest.raises(TextEncoderError):
        agent.act_views(views, "", proprio)
    with pytest.raises(ValueError, match="views"):
        agent.act_views(torch.zeros(5, 7, 64, 64), "push", proprio)
    with pytest.raises(ValueError, match="proprio"):
        agent.act_views(views, "push", [1.0, 0.0])
    with pytest.raises(ValueError, match="proprio"):
        agent.act_views(views, "push", [1.0, 0.0, float("nan"), 1.0])


def test_mismatched_renderer_is_refused(agent, encoder):
    other = OrthoRenderer(agent.renderer.workspace, image_size=64)
    with pytest.raises(CheckpointError):
        Agent(agent.model, other, encoder, agent.proprio)
    moved = OrthoRenderer(Workspace(center=(0.5, 0.0, 0.3), size=0.65), image_size=110)
    with pytest.raises(CheckpointError, match="workspace"):
        Agent(agent.model, moved, encoder, agent.proprio)


def test_output_to_action_decodes_heads():
    ws = Workspace.sim_table()
    r = OrthoRenderer(ws, image_size=20)
    target = np.array([0.5, 0.1, 0.2])
    uv, _ = r.project(torch.tensor(target)[None])
    coords = torch.arange(20.0)
    d2 = (coords[None, :, None] - uv[:, 0, 1, None, None]) ** 2 + (coords[None, None, :] - uv[:, 0, 0, None, None]) ** 2
    rotation = torch.zeros(1, 3, 72)
    rotation[0, 0, 0], rotation[0, 1, 36], rotation[0, 2, 54] = 5, 5, 5  # roll 180, pitch 0, yaw 90
    out = MVTOutput(
        heatmaps=(-d2 / 4.5).float()[None], rotation=rotation,
        gripper=torch.tensor([[2.0, -1.0]]), collision=torch.tensor([[-1.0, 3.0]]),
    )
    a = output_to_action(out, r)
    np.testing.assert_allclose(a.position, target, atol=ws.size / 20)
    np.testing.assert_array_equal(a.rotation_bins, [0, 36, 54])
    np.testing.assert_allclose(a.quaternion, bins_to_quat([0, 36, 54]))
    assert a.gripper_open is False and a.ignore_collisions is True
