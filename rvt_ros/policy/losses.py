"""Training losses (paper section 3, "Loss Function").

- translation: per view, cross-entropy between the softmax over the S*S heatmap and a truncated
  Gaussian (sigma ~1.5 px, cut at 3 sigma, normalized to sum 1) around the target's projection;
- rotation: cross-entropy on each of the three Euler-angle bins (72 classes);
- gripper open and ignore-collisions: 2-class cross-entropy each (index 1 = open / = ignore).
"""
from __future__ import annotations

from dataclasses import dataclass

import torch
import torch.nn.functional as F

from rvt_ros.policy.rotation import quat_to_bins


@dataclass
class LossWeights:
    translation: float = 1.0
    rotation: float = 1.0
    gripper: float = 1.0
    collision: float = 1.0


def gaussian_heatmap_targets(
    uv: torch.Tensor, image_size: int, sigma_px: float = 1.5, truncate_sigmas: float = 3.0
) -> torch.Tensor:
    """(..., 2) pixel (col, row), integer = pixel centre -> (..., S, S) target distributions.

    exp(-d^2 / (2 sigma^2)) with d the distance from each pixel centre to uv, zero beyond
    truncate_sigmas * sigma, normalized to sum 1. A target that falls off the image (no pixel
    within the truncation radius) gets its nearest in-image pixel as a one-hot target."""
    uv = uv.float()
    coords = torch.arange(image_size, dtype=torch.float32, device=uv.device)
    d_col = coords - uv[..., 0:1]  # (..., S)
    d_row = coords - uv[..., 1:2]
    dist2 = d_row[..., :, None] ** 2 + d_col[..., None, :] ** 2  # (..., S, S)
    hm = torch.exp(-dist2 / (2.0 * sigma_px**2))
    hm = torch.where(dist2 <= (truncate_sigmas * sigma_px) ** 2, hm, torch.zeros_like(hm))
    total = hm.sum(dim=(-2, -1), keepdim=True)
    # off-image targets: one-hot at the clamped pixel, so the loss stays finite and points the right way
    nearest = uv.round().clamp(0, image_size - 1).long()
    one_hot = torch.zeros_like(hm).flatten(-2)
    one_hot.scatter_(-1, (nearest[..., 1] * image_size + nearest[..., 0])[..., None], 1.0)
    one_hot = one_hot.view_as(hm)
    return torch.where(total > 0, hm / total.clamp(min=1e-12), one_hot)


def make_targets(renderer, positions, quaternions, gripper_open, ignore_collisions, sigma_px: float = 1.5) -> dict:
    """Keyframe actions -> the targets dict of rvt_losses (the one place training builds them).

    positions (B, 3) m, quaternions (B, 4) x y z w (already yaw-canonicalized), gripper_open (B,),
    ignore_collisions (B,) bool/int; renderer: the OrthoRenderer the views were made with."""
    positions = torch.as_tensor(positions, dtype=torch.float32)
    uv, _ = renderer.project(positions[:, None, :])  # (B, V, 1, 2)
    bins = quat_to_bins(torch.as_tensor(quaternions, dtype=torch.float64).cpu().numpy())
    return {
        "heatmaps": gaussian_heatmap_targets(uv[:, :, 0], renderer.image_size, sigma_px),
        "rotation_bins": torch.as_tensor(bins, dtype=torch.long),
        "gripper_open": torch.as_tensor(gripper_open).long().view(-1),
        "ignore_collisions": torch.as_tensor(ignore_collisions).long().view(-1),
    }


def heatmap_cross_entropy(logits: torch.Tensor, targets: torch.Tensor) -> torch.Tensor:
    """(B, V, S, S) logits, (B, V, S, S) target distributions -> scalar: mean over views and batch."""
    log_probs = F.log_softmax(logits.float().flatten(2), dim=-1)
    return -(targets.flatten(2) * log_probs).sum(-1).mean()


def rvt_losses(output, targets: dict, weights: LossWeights = LossWeights()) -> dict[str, torch.Tensor]:
    """Sum of the paper's losses.

    output: MVTOutput (.heatmaps (B,V,S,S), .rotation (B,3,72), .gripper (B,2), .collision (B,2)).
    targets: "heatmaps" (B,V,S,S) distributions (gaussian_heatmap_targets), "rotation_bins" (B,3) int,
             "gripper_open" (B,) int/bool, "ignore_collisions" (B,) int/bool.
    Returns {"total", "translation", "rotation", "gripper", "collision"} (scalars; total has grad)."""
    translation = heatmap_cross_entropy(output.heatmaps, targets["heatmaps"])
    rotation_bins = targets["rotation_bins"].long()
    # one cross-entropy per Euler angle, summed (as the official code does)
    rotation = sum(F.cross_entropy(output.rotation[:, axis].float(), rotation_bins[:, axis]) for axis in range(3))
    gripper = F.cross_entropy(output.gripper.float(), targets["gripper_open"].long())
    collision = F.cross_entropy(output.collision.float(), targets["ignore_collisions"].long())
    total = (
        weights.translation * translation
        + weights.rotation * rotation
        + weights.gripper * gripper
        + weights.collision * collision
    )
    return {"total": total, "translation": translation, "rotation": rotation, "gripper": gripper, "collision": collision}
