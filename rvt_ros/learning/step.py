"""One optimizer step of RVT training with nothing but torch: MVT forward, the paper's losses,
backward, gradient clipping, the optimizer's step. The trainer (rvt_ros.learning.train) and the GPU
check (rvt_ros.benchmarks.gpu) take their steps here."""
from __future__ import annotations

import torch
from torch.profiler import record_function

from rvt_ros.policy.losses import LossWeights, rvt_losses


def optimizer_step(model, optimizer, views, proprio, lang, lang_mask, targets: dict, weights: LossWeights = LossWeights(),
                   precision: str = "fp32", grad_clip_norm: float | None = None, forward=None) -> tuple[dict[str, torch.Tensor], float | None]:
    """views (B, V, 7, S, S), proprio (B, P), lang (B, L, D), lang_mask (B, L) bool and targets (as
    policy.losses.make_targets makes them), all on the model's device -> (losses: name -> detached
    scalar tensor, the gradient norm before clipping or None without grad_clip_norm).

    forward: what to call instead of `model` (its DistributedDataParallel wrapper); the optimizer
    steps `model`'s parameters at whatever learning rate it holds."""
    model.train()
    with record_function("forward"):  # the parts `rvt-ros bench train` profiles
        out = (forward or model)(views, proprio, lang, lang_mask, precision=precision)
    with record_function("loss"):
        losses = rvt_losses(out, targets, weights)
    with record_function("backward"):
        optimizer.zero_grad(set_to_none=True)
        losses["total"].backward()
    with record_function("optimizer"):
        grad_norm = float(torch.nn.utils.clip_grad_norm_(model.parameters(), grad_clip_norm)) if grad_clip_norm else None
        optimizer.step()
    return {k: v.detach() for k, v in losses.items()}, grad_norm
