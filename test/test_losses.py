import pytest
import torch

from rvt_ros.policy.losses import LossWeights, gaussian_heatmap_targets, heatmap_cross_entropy, rvt_losses


def test_gaussian_targets_are_truncated_distributions():
    uv = torch.tensor([[10.0, 5.0], [3.3, 7.6]])
    t = gaussian_heatmap_targets(uv, 20, sigma_px=1.5)
    assert t.shape == (2, 20, 20)
    torch.testing.assert_close(t.sum(dim=(-2, -1)), torch.ones(2))
    assert t[0].argmax() == 5 * 20 + 10  # row 5, col 10
    assert t[0, 5, 15] == 0 and t[0, 5, 14] > 0  # cut at 3 sigma = 4.5 px
    # sub-pixel target: the mean of the distribution is the target
    cols = torch.arange(20.0)
    mean_col = (t[1].sum(0) * cols).sum()
    mean_row = (t[1].sum(1) * cols).sum()
    assert float(mean_col) == pytest.approx(3.3, abs=0.02) and float(mean_row) == pytest.approx(7.6, abs=0.02)
    # off the image: one-hot at the nearest pixel
    off = gaussian_heatmap_targets(torch.tensor([[-30.0, 4.0]]), 20)
    assert off.sum() == 1 and off[0, 4, 0] == 1


def test_heatmap_cross_entropy_is_minimal_at_target():
    target = gaussian_heatmap_targets(torch.tensor([[[6.0, 6.0]]]), 12)  # (1, 1, 12, 12)
    good = heatmap_cross_entropy(torch.log(target + 1e-9), target)
    bad = heatmap_cross_entropy(torch.zeros_like(target), target)
    assert good < bad


class Out:
    def __init__(self, B, V, S):
        self.heatmaps = torch.zeros(B, V, S, S, requires_grad=True)
        self.rotation = torch.zeros(B, 3, 72, requires_grad=True)
        self.gripper = torch.zeros(B, 2, requires_grad=True)
        self.collision = torch.zeros(B, 2, requires_grad=True)


def test_rvt_losses_values_and_gradients():
    B, V, S = 2, 5, 8
    out = Out(B, V, S)
    targets = {
        "heatmaps": gaussian_heatmap_targets(torch.full((B, V, 2), 3.0), S),
        "rotation_bins": torch.tensor([[0, 36, 71], [5, 6, 7]]),
        "gripper_open": torch.tensor([1, 0]),
        "ignore_collisions": torch.tensor([0, 0]),
    }
    losses = rvt_losses(out, targets)
    values = {k: v.detach() for k, v in losses.items()}
    log = torch.log
    assert float(values["rotation"]) == pytest.approx(3 * float(log(torch.tensor(72.0))), rel=1e-5)
    assert float(values["gripper"]) == pytest.approx(float(log(torch.tensor(2.0))), rel=1e-5)
    assert float(values["translation"]) == pytest.approx(float(log(torch.tensor(64.0))), rel=1e-5)
    losses["total"].backward()
    for t in (out.heatmaps, out.rotation, out.gripper, out.collision):
        assert t.grad is not None and t.grad.abs().sum() > 0
    w = rvt_losses(out, targets, LossWeights(translation=0, rotation=0, gripper=1, collision=0))
    assert float(w["total"].detach()) == pytest.approx(float(w["gripper"].detach()))


def test_make_targets_from_keyframes():
    import numpy as np

    from rvt_ros.core.workspace import Workspace
    from rvt_ros.perception.render import OrthoRenderer
    from rvt_ros.policy.decode import heatmaps_to_point
    from rvt_ros.policy.losses import make_targets
    from rvt_ros.policy.rotation import euler_deg_to_quat

    ws = Workspace.sim_table()
    r = OrthoRenderer(ws, image_size=40)
    positions = np.array([[0.5, 0.1, 0.1], [0.6, -0.2, 0.3]])
    quats = euler_deg_to_quat([[180.0, 0.0, 90.0], [180.0, 10.0, -45.0]])
    t = make_targets(r, positions, quats, [True, False], [0, 1])
    assert t["heatmaps"].shape == (2, 5, 40, 40)
    assert t["rotation_bins"].tolist() == [[0, 36, 54], [0, 38, 27]]
    assert t["gripper_open"].tolist() == [1, 0] and t["ignore_collisions"].tolist() == [0, 1]
    # the targets decode back to the positions (log of the target as logits)
    decoded = heatmaps_to_point(torch.log(t["heatmaps"] + 1e-12), r).numpy()
    np.testing.assert_allclose(decoded, positions, atol=ws.size / 40)
