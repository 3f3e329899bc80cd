"""The whole chain in one test: renderer -> targets -> losses -> MVT -> Agent decoding agrees with
the target after fitting one scene (catches any convention mismatch between the pieces)."""
import numpy as np
import torch

from rvt_ros.core.workspace import Workspace
from rvt_ros.perception.render import OrthoRenderer
from rvt_ros.policy.agent import Agent
from rvt_ros.policy.losses import make_targets, rvt_losses
from rvt_ros.policy.mvt import MVT, MVTConfig
from rvt_ros.policy.proprio import ProprioSpec, make_proprio
from rvt_ros.policy.rotation import euler_deg_to_quat, geodesic_deg
from rvt_ros.policy.text import TextEncoder


class HashEncoder(TextEncoder):
    """A deterministic stand-in text encoder (keeps this test free of the 5 s MiniLM load)."""

    name, token_dim, max_tokens = "hash", 8, 4

    def _encode(self, text):
        g = torch.Generator().manual_seed(sum(map(ord, text)))
        return self._pad(torch.randn(2, self.token_dim, generator=g))


def test_fitted_agent_acts_on_its_target():
    torch.manual_seed(0)
    ws = Workspace.sim_table()
    renderer = OrthoRenderer(ws, image_size=44)
    config = MVTConfig.from_dict({
        **MVTConfig.cpu().to_dict(), "image_size": 44, "lang_len": 4, "lang_dim": 8, "view_layers": 1, "joint_layers": 1,
        "workspace_center": list(ws.center), "workspace_size_m": ws.size,
    })
    model = MVT(config)
    encoder = HashEncoder()

    rng = np.random.default_rng(0)
    table = np.c_[rng.uniform(0.3, 0.8, (3000, 2)) - [0, 0.25], np.full(3000, 0.01)]
    cube = np.array([0.6, 0.1, 0.03]) + rng.uniform(-0.02, 0.02, (600, 3))
    points = np.r_[table, cube].astype(np.float32)
    colors = np.r_[np.full((3000, 3), 0.5), np.tile([1.0, 0.1, 0.1], (600, 1))].astype(np.float32)
    views = renderer.render(points, colors)

    target_position = np.array([[0.6, 0.1, 0.08]])  # above the red cube
    target_quat = euler_deg_to_quat([[180.0, 0.0, 30.0]])
    targets = make_targets(renderer, target_position, target_quat, [False], [True])
    proprio = make_proprio(True, [0.04, 0.04], 0, 25)
    tokens, mask = encoder.encode_batch(["pick up the red cube"])
    optimizer = torch.optim.Adam(model.parameters(), lr=3e-3)
    for _ in range(80):
        losses = rvt_losses(model(views[None], torch.tensor(proprio)[None], tokens, mask), targets)
        optimizer.zero_grad()
        losses["total"].backward()
        optimizer.step()

    agent = Agent(model, renderer, encoder, ProprioSpec(max_steps=25))
    action = agent.act(points, colors, "pick up the red cube", proprio)
    voxel = ws.size / 44
    assert np.abs(action.position - target_position[0]).max() < 1.5 * voxel
    assert geodesic_deg(action.quaternion, target_quat[0]) < 1e-3
    assert action.gripper_open is False and action.ignore_collisions is True
