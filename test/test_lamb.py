"""LAMB (rvt_ros.learning.lamb) against hand-computed steps, and the warm-up + cosine schedule."""
from __future__ import annotations

import copy
import math

import numpy as np
import pytest
import torch

from rvt_ros.learning.lamb import Lamb
from rvt_ros.learning.schedule import WarmupCosine, scaled_lr


def _one_step(w, g, **kw):
    p = torch.nn.Parameter(torch.tensor(w, dtype=torch.float64))
    opt = Lamb([p], **kw)
    p.grad = torch.tensor(g, dtype=torch.float64)
    opt.step()
    return p.detach().numpy(), opt


def test_first_step_matches_hand_computation():
    # w = (3, 4): ||w|| = 5. g = (0.1, -0.2). Step 1: m_hat = g, v_hat = g^2, so with eps = 0 the Adam
    # direction is sign(g) = (1, -1); u = (1, -1) + 0.01 * (3, 4) = (1.03, -0.96), ||u|| = sqrt(1.9825)
    # = 1.4080128; trust = 5 / 1.4080128 = 3.5511040; w' = w - 0.1 * 3.5511040 * u.
    w, _ = _one_step([3.0, 4.0], [0.1, -0.2], lr=0.1, eps=0.0, weight_decay=0.01, clamp_value=None)
    np.testing.assert_allclose(w, [3 - 0.1 * 3.5511040 * 1.03, 4 + 0.1 * 3.5511040 * 0.96], rtol=1e-6)
    np.testing.assert_allclose(w, [2.6342363, 4.3409060], rtol=1e-6)


def test_clamp_value_and_trust_clip():
    # the same step with phi(||w||) = min(5, 2) = 2: trust = 2 / 1.4080128 = 1.4204416
    w, _ = _one_step([3.0, 4.0], [0.1, -0.2], lr=0.1, eps=0.0, weight_decay=0.01, clamp_value=2.0)
    np.testing.assert_allclose(w, [3 - 0.14204416 * 1.03, 4 + 0.14204416 * 0.96], rtol=1e-6)
    # trust_clip caps the ratio (3.55 here) at 1: a plain step of lr * u
    w, _ = _one_step([3.0, 4.0], [0.1, -0.2], lr=0.1, eps=0.0, weight_decay=0.01, clamp_value=None, trust_clip=True)
    np.testing.assert_allclose(w, [3 - 0.103, 4 + 0.096], rtol=1e-9)


def test_zero_weights_take_a_plain_adam_step():
    # ||w|| = 0 (a bias initialised at 0): trust ratio 1, so w' = -lr * sign(g) on step 1
    w, _ = _one_step([0.0, 0.0, 0.0], [0.5, -2.0, 1e-3], lr=0.01, eps=0.0, weight_decay=0.1)
    np.testing.assert_allclose(w, [-0.01, 0.01, -0.01], rtol=1e-9)


def test_second_step_moments_and_bias_correction():
    """Two steps against the algorithm written out in numpy (float64)."""
    w0, g1, g2 = np.array([1.0, -2.0, 0.5]), np.array([0.3, 0.1, -0.4]), np.array([-0.1, 0.2, 0.3])
    lr, b1, b2, eps, wd = 0.05, 0.9, 0.99, 1e-8, 0.02
    p = torch.nn.Parameter(torch.tensor(w0))
    opt = Lamb([p], lr=lr, betas=(b1, b2), eps=eps, weight_decay=wd, clamp_value=None)
    w, m, v = w0.copy(), np.zeros(3), np.zeros(3)
    for t, g in enumerate((g1, g2), start=1):
        p.grad = torch.tensor(g)
        opt.step()
        m = b1 * m + (1 - b1) * g
        v = b2 * v + (1 - b2) * g * g
        u = (m / (1 - b1**t)) / (np.sqrt(v / (1 - b2**t)) + eps) + wd * w
        w = w - lr * np.linalg.norm(w) / np.linalg.norm(u) * u
    np.testing.assert_allclose(p.detach().numpy(), w, rtol=1e-12)
    assert opt.state[p]["step"] == 2


def test_layers_are_scaled_separately_and_state_round_trips():
    torch.manual_seed(0)
    model = torch.nn.Sequential(torch.nn.Linear(4, 8), torch.nn.ReLU(), torch.nn.Linear(8, 1))
    opt = Lamb(model.parameters(), lr=0.02, weight_decay=0.01)
    x, y = torch.randn(64, 4), torch.randn(64, 1)
    losses = []
    for _ in range(60):
        loss = torch.nn.functional.mse_loss(model(x), y)
        opt.zero_grad()
        loss.backward()
        opt.step()
        losses.append(loss.item())
    assert losses[-1] < 0.8 * losses[0]
    # a fresh optimizer loaded from state_dict continues identically
    clone = torch.nn.Sequential(torch.nn.Linear(4, 8), torch.nn.ReLU(), torch.nn.Linear(8, 1))
    clone.load_state_dict(model.state_dict())
    opt2 = Lamb(clone.parameters(), lr=0.02, weight_decay=0.01)
    opt2.load_state_dict(copy.deepcopy(opt.state_dict()))  # as if read back from a file
    for m, o in ((model, opt), (clone, opt2)):
        loss = torch.nn.functional.mse_loss(m(x), y)
        o.zero_grad()
        loss.backward()
        o.step()
    for a, b in zip(model.parameters(), clone.parameters()):
        torch.testing.assert_close(a, b, rtol=0, atol=0)


def test_bad_arguments_are_refused():
    p = [torch.nn.Parameter(torch.zeros(2))]
    for kw in ({"lr": -1}, {"betas": (1.0, 0.9)}, {"weight_decay": -0.1}, {"clamp_value": 0.0}):
        with pytest.raises(ValueError):
            Lamb(p, **kw)


def test_warmup_then_cosine():
    s = WarmupCosine(base_lr=1e-3, warmup_steps=10, total_steps=110, final_lr=1e-5)
    assert s.lr(0) == pytest.approx(1e-4)
    assert s.lr(4) == pytest.approx(5e-4)
    assert s.lr(9) == pytest.approx(1e-3)  # the ramp ends at the peak
    assert s.lr(10) == pytest.approx(1e-3)
    assert s.lr(60) == pytest.approx(1e-5 + (1e-3 - 1e-5) * 0.5)  # half way through the decay
    assert s.lr(35) == pytest.approx(1e-5 + (1e-3 - 1e-5) * 0.5 * (1 + math.cos(math.pi / 4)))
    assert s.lr(110) == pytest.approx(1e-5) and s.lr(500) == pytest.approx(1e-5)
    lrs = [s.lr(k) for k in range(10, 111)]
    assert all(a >= b for a, b in zip(lrs, lrs[1:]))  # monotone decay
    opt = Lamb([torch.nn.Parameter(torch.zeros(1))], lr=0.5)
    assert s.apply(opt, 4) == pytest.approx(5e-4) and opt.param_groups[0]["lr"] == pytest.approx(5e-4)
    assert WarmupCosine(1e-3, 0, 10).lr(0) == pytest.approx(1e-3)
    with pytest.raises(ValueError):
        WarmupCosine(1e-3, 10, 0)


def test_linear_scaling_of_the_paper_lr():
    assert scaled_lr(24) == pytest.approx(2.4e-4)
    assert scaled_lr(8) == pytest.approx(0.8e-4)
    assert scaled_lr(48) == pytest.approx(4.8e-4)
    with pytest.raises(ValueError):
        scaled_lr(0)
