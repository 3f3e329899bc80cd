"""Test-time shift ensemble: one decision from several copies of the scene, each moved by whole grid cells.

The ViT sees the views in patches (11 px = 6.5 cm for the cpu preset at 110 px over 0.65 m), so
where an object falls in the patch grid changes what the model sees. Training moves every cloud by
up to +-0.125 m (SE(3) augmentation), so a copy moved by a few centimetres is in distribution. Each
copy's heatmaps are moved back onto the original views and the copies' probabilities averaged, per
view for translation and per output for rotation, gripper and collision.
"""
from __future__ import annotations

import torch

from rvt_ros.policy.mvt import MVTOutput

_MIN_PROBABILITY = 1e-12  # floor before the log: a pixel no copy covers (a moved border) stays finite


def shift_pattern(copies: int, patch_size: int) -> list[tuple[int, int, int]]:
    """copies >= 1 -> that many moves (cells along x, y, z), the first (0, 0, 0). Copy j moves every
    axis by round(j * patch_size / copies) cells, taken in (-patch_size/2, patch_size/2] so that the
    copies spread evenly over the patch grid with the smallest moves."""
    if int(copies) != copies or copies < 1:
        raise ValueError(f"copies must be a positive integer, got {copies!r}")
    moves = []
    for j in range(int(copies)):
        offset = round(j * patch_size / copies) % patch_size
        if offset > patch_size / 2:
            offset -= patch_size
        moves.append((offset, offset, offset))
    return moves


def shifted_copies(views: torch.Tensor, moves, renderer) -> torch.Tensor:
    """(V, 7, S, S) views -> (K, V, 7, S, S): the views of the cloud moved by each of the K moves."""
    return torch.stack([views if not any(m) else renderer.shift(views, m) for m in moves])


def combine(output: MVTOutput, moves, renderer) -> MVTOutput:
    """The model's output on shifted_copies (batch K) -> one output (batch 1) on the original views.

    heatmaps (1, V, S, S) and rotation (1, 3, bins), gripper (1, 2), collision (1, 2) are the log of
    the copies' mean probabilities (so softmax gives that mean back); features are the first copy's."""
    K, V, S, _ = output.heatmaps.shape
    probs = torch.softmax(output.heatmaps.float().flatten(2), dim=-1).view(K, V, S, S)
    # a copy's pixel (r, c) shows the world point that the original views show at (r - dr, c - dc)
    back = torch.stack([renderer.shift_pixels(p, [-m for m in move], 0.0) for p, move in zip(probs, moves)])
    heatmaps = back.mean(0, keepdim=True).clamp_min(_MIN_PROBABILITY).log()

    def mean_log_softmax(logits):
        return torch.softmax(logits.float(), dim=-1).mean(0, keepdim=True).clamp_min(_MIN_PROBABILITY).log()

    features = output.features[:1] if output.features is not None else None
    return MVTOutput(heatmaps, mean_log_softmax(output.rotation), mean_log_softmax(output.gripper), mean_log_softmax(output.collision), features)
