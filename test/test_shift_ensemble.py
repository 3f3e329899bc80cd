"""Test-time shift ensemble: moves over the patch grid, heatmaps moved back, probabilities averaged."""
import numpy as np
import pytest
import torch

from rvt_ros.core.workspace import Workspace
from rvt_ros.perception.render import OrthoRenderer
from rvt_ros.policy.agent import Agent, output_to_action
from rvt_ros.policy.decode import decode_translation
from rvt_ros.policy.mvt import MVTOutput
from rvt_ros.policy.proprio import make_proprio
from rvt_ros.policy.shift_ensemble import combine, shift_pattern, shifted_copies

WS = Workspace.sim_table()


def test_the_pattern_spreads_the_copies_over_one_patch():
    assert shift_pattern(1, 11) == [(0, 0, 0)]
    moves = shift_pattern(3, 11)
    assert moves == [(0, 0, 0), (4, 4, 4), (-4, -4, -4)]
    for k in (2, 4, 5):
        offsets = sorted(m[0] % 11 for m in shift_pattern(k, 11))
        assert len(set(offsets)) == k and all(abs(m[0]) <= 5 for m in shift_pattern(k, 11))
    with pytest.raises(ValueError):
        shift_pattern(0, 11)


def peak_heatmaps(renderer, point, sharpness=200.0):
    """(V, S, S) logits that peak where `point` (3,) projects in each view."""
    S = renderer.image_size
    uv, _ = renderer.project(torch.tensor(point, dtype=torch.float32)[None])
    rows, cols = torch.meshgrid(torch.arange(S, dtype=torch.float32), torch.arange(S, dtype=torch.float32), indexing="ij")
    return torch.stack([-((cols - u[0, 0]) ** 2 + (rows - u[0, 1]) ** 2) / S * sharpness for u in uv])


def test_combined_heatmaps_peak_where_the_copies_agree_on_the_original_scene():
    r = OrthoRenderer(WS, image_size=44)
    target = np.asarray(WS.center) + [0.05, -0.08, -0.1]
    moves = shift_pattern(3, 11)
    d = r.pixel_size_m
    # each copy saw the scene moved, so its heatmaps peak at the moved target
    heatmaps = torch.stack([peak_heatmaps(r, target + np.asarray(m) * d) for m in moves])
    rotation = torch.randn(3, 3, 72)
    output = MVTOutput(heatmaps, rotation, torch.tensor([[0.0, 3.0], [0.0, 1.0], [2.0, 0.0]]), torch.zeros(3, 2))
    one = combine(output, moves, r)
    assert one.heatmaps.shape == (1, 5, 44, 44) and one.rotation.shape == (1, 3, 72)
    assert np.abs(decode_translation(one.heatmaps[0], r).point.numpy() - target).max() < d
    # averaged probabilities: softmax of the result gives the copies' mean back
    torch.testing.assert_close(torch.softmax(one.rotation[0], -1), torch.softmax(rotation, -1).mean(0))
    torch.testing.assert_close(torch.softmax(one.gripper[0], -1), torch.softmax(output.gripper, -1).mean(0))
    # a copy that saw the target unmoved would disagree: decoding its heatmaps alone is off by the move
    assert np.abs(decode_translation(heatmaps[1], r).point.numpy() - target).max() > 3 * d


def test_an_agent_with_shifted_copies_decides_once_per_call():
    agent = Agent.untrained("cpu", test_time_shifts=3)
    rng = np.random.default_rng(0)
    ws = agent.renderer.workspace
    points = (np.asarray(ws.center) + rng.uniform(-0.2, 0.2, (3000, 3))).astype(np.float32)
    colors = rng.uniform(0, 1, (3000, 3)).astype(np.float32)
    proprio = make_proprio(True, [0.04, 0.04], 0, agent.max_steps)
    a = agent.act(points, colors, "push the red button", proprio)
    assert agent.last_output.heatmaps.shape == (1, 5, agent.renderer.image_size, agent.renderer.image_size)
    assert ws.contains(a.position[None])[0]
    # the action is the decoding of the combined output, and the copies were the moved views
    b = output_to_action(agent.last_output, agent.renderer)
    np.testing.assert_allclose(a.position, b.position)
    copies = shifted_copies(agent.last_views, agent.shift_moves, agent.renderer)
    assert copies.shape[0] == 3 and torch.equal(copies[0], agent.last_views) and not torch.equal(copies[1], copies[0])
