"""Learning-rate schedule: linear warm-up, then cosine decay (the paper: cosine decay with a 2k-step
warm start over 100k steps).

    schedule = WarmupCosine(base_lr=2.4e-4, warmup_steps=2000, total_steps=100_000)
    schedule.lr(step)                 # step = optimizer steps already taken (0-based)
    schedule.apply(optimizer, step)   # writes lr into every param group

The schedule is a pure function of the step, so resuming a run needs only the step.
"""
from __future__ import annotations

import math
from dataclasses import asdict, dataclass


def scaled_lr(batch_size: int, reference_lr: float = 2.4e-4, reference_batch: int = 24) -> float:
    """The linear scaling rule: the paper's 2.4e-4 at batch 24, scaled with the (global) batch size."""
    if batch_size < 1:
        raise ValueError(f"batch_size must be >= 1, got {batch_size}")
    return reference_lr * batch_size / reference_batch


@dataclass(frozen=True)
class WarmupCosine:
    """base_lr: peak learning rate; warmup_steps: linear ramp base_lr*(step+1)/warmup_steps for
    step < warmup_steps; then cosine from base_lr down to final_lr at total_steps (held after)."""

    base_lr: float
    warmup_steps: int
    total_steps: int
    final_lr: float = 0.0

    def __post_init__(self):
        if self.base_lr < 0 or self.final_lr < 0:
            raise ValueError(f"learning rates must be >= 0, got base {self.base_lr}, final {self.final_lr}")
        if self.warmup_steps < 0 or self.total_steps < 1:
            raise ValueError(f"need warmup_steps >= 0 and total_steps >= 1, got {self.warmup_steps}, {self.total_steps}")

    def lr(self, step: int) -> float:
        if step < 0:
            raise ValueError(f"step must be >= 0, got {step}")
        if step < self.warmup_steps:
            return self.base_lr * (step + 1) / self.warmup_steps
        decay_steps = max(1, self.total_steps - self.warmup_steps)
        progress = min(1.0, (step - self.warmup_steps) / decay_steps)
        return self.final_lr + (self.base_lr - self.final_lr) * 0.5 * (1.0 + math.cos(math.pi * progress))

    def apply(self, optimizer, step: int) -> float:
        lr = self.lr(step)
        for group in optimizer.param_groups:
            group["lr"] = lr
        return lr

    def to_dict(self) -> dict:
        return asdict(self)
