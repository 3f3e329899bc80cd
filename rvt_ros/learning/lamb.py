"""LAMB: layer-wise adaptive moments for large-batch training (You et al. 2019, "Large Batch
Optimization for Deep Learning: Training BERT in 76 minutes", Algorithm 2), the optimizer RVT and
PerAct train with.

Per parameter tensor w (one "layer") with gradient g, at step t = 1, 2, ...:

    m = beta1 * m + (1 - beta1) * g                    Adam moments
    v = beta2 * v + (1 - beta2) * g^2
    m_hat = m / (1 - beta1^t), v_hat = v / (1 - beta2^t)   bias correction (bias_correction=True)
    u = m_hat / (sqrt(v_hat) + eps) + weight_decay * w     decoupled weight decay, inside the update
    phi = min(||w||, clamp_value)                      (clamp_value None: phi = ||w||)
    trust = phi / ||u||  if phi > 0 and ||u|| > 0 else 1   layer-wise trust ratio
    trust = min(trust, 1)                              only with trust_clip=True
    w = w - lr * trust * u

Written here because timm's Lamb needs torchvision, which does not import beside our CPU torch
(the PyPI torchvision wheel fails with "operator torchvision::nms does not exist"). Optimizer state per parameter: "step" (int), "exp_avg",
"exp_avg_sq" (tensors like w); `state_dict()` is torch's, plain tensors and numbers only.
"""
from __future__ import annotations

import torch


class Lamb(torch.optim.Optimizer):
    """params, lr, betas (beta1, beta2), eps, weight_decay (decoupled, scaled by the trust ratio),
    clamp_value: upper bound on the weight norm phi(||w||) (None = no bound), trust_clip: cap the
    trust ratio at 1, bias_correction: Adam's bias correction of the moments."""

    def __init__(self, params, lr: float = 1e-3, betas: tuple[float, float] = (0.9, 0.999), eps: float = 1e-6,
                 weight_decay: float = 0.0, clamp_value: float | None = 10.0, trust_clip: bool = False,
                 bias_correction: bool = True):
        if not lr >= 0:
            raise ValueError(f"lr must be >= 0, got {lr}")
        if not (0 <= betas[0] < 1 and 0 <= betas[1] < 1):
            raise ValueError(f"betas must be in [0, 1), got {betas}")
        if not eps >= 0:
            raise ValueError(f"eps must be >= 0, got {eps}")
        if not weight_decay >= 0:
            raise ValueError(f"weight_decay must be >= 0, got {weight_decay}")
        if clamp_value is not None and not clamp_value > 0:
            raise ValueError(f"clamp_value must be > 0 or None, got {clamp_value}")
        defaults = dict(lr=lr, betas=tuple(betas), eps=eps, weight_decay=weight_decay, clamp_value=clamp_value,
                        trust_clip=trust_clip, bias_correction=bias_correction)
        super().__init__(params, defaults)

    @torch.no_grad()
    def step(self, closure=None):
        loss = None
        if closure is not None:
            with torch.enable_grad():
                loss = closure()
        for group in self.param_groups:
            beta1, beta2 = group["betas"]
            for p in group["params"]:
                if p.grad is None:
                    continue
                grad = p.grad
                if grad.is_sparse:
                    raise RuntimeError("Lamb does not support sparse gradients")
                state = self.state[p]
                if not state:
                    state["step"] = 0
                    state["exp_avg"] = torch.zeros_like(p, memory_format=torch.preserve_format)
                    state["exp_avg_sq"] = torch.zeros_like(p, memory_format=torch.preserve_format)
                state["step"] = int(state["step"]) + 1
                t = state["step"]
                m, v = state["exp_avg"], state["exp_avg_sq"]
                m.mul_(beta1).add_(grad, alpha=1 - beta1)
                v.mul_(beta2).addcmul_(grad, grad, value=1 - beta2)
                if group["bias_correction"]:
                    m_hat, v_hat = m / (1 - beta1**t), v / (1 - beta2**t)
                else:
                    m_hat, v_hat = m, v
                update = m_hat / (v_hat.sqrt() + group["eps"])
                if group["weight_decay"]:
                    update.add_(p, alpha=group["weight_decay"])
                w_norm = p.norm(p=2)
                if group["clamp_value"] is not None:
                    w_norm = w_norm.clamp(max=group["clamp_value"])
                u_norm = update.norm(p=2)
                # a zero-norm layer (e.g. a bias initialised at 0) takes a plain Adam step
                trust = torch.where((w_norm > 0) & (u_norm > 0), w_norm / u_norm, torch.ones_like(w_norm))
                if group["trust_clip"]:
                    trust = trust.clamp(max=1.0)
                p.add_(update * trust, alpha=-group["lr"])
        return loss
