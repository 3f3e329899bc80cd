"""Held-out offline metrics of keyframe predictions (no simulator): how far the decoded action is from
the demonstrated one.

Per sample:
- translation_error_mm: distance from the decoded translation (rvt_ros.policy.decode, the policy's
  decoder) to the target position;
- rotation_error_deg: geodesic angle between the predicted orientation (argmax Euler bins) and the
  target, the smaller of the two because a parallel gripper turned 180 degrees about its approach
  axis is the same grasp; rotation_bins_correct: all three Euler bins equal the target's bins;
- gripper_correct, collision_correct: the open / ignore-collisions flags.
`summarize` averages them (means, medians of the errors, accuracies).
"""
from __future__ import annotations

import numpy as np
import torch

from rvt_ros.policy.decode import decode_translation
from rvt_ros.policy.rotation import bins_to_quat, flip_about_tool_z, geodesic_deg, quat_to_bins


def sample_errors(output, renderer, positions, quaternions, gripper_open, ignore_collisions) -> dict[str, np.ndarray]:
    """output: MVTOutput of B samples; positions (B, 3) m; quaternions (B, 4) x y z w; flags (B,).
    -> per-sample arrays (B,) of the metrics in the module docstring."""
    positions = np.asarray(positions, dtype=float).reshape(-1, 3)
    quaternions = np.asarray(quaternions, dtype=float).reshape(-1, 4)
    B = len(positions)
    predicted = np.stack([decode_translation(output.heatmaps[i].float().cpu(), renderer).point.double().numpy() for i in range(B)])
    bins = output.rotation.argmax(-1).cpu().numpy()  # (B, 3)
    q_pred = bins_to_quat(bins)
    rotation = np.minimum(geodesic_deg(q_pred, quaternions), geodesic_deg(q_pred, flip_about_tool_z(quaternions)))
    gripper = output.gripper.argmax(-1).cpu().numpy().astype(bool)
    collision = output.collision.argmax(-1).cpu().numpy().astype(bool)
    return {
        "translation_error_mm": 1000.0 * np.linalg.norm(predicted - positions, axis=1),
        "rotation_error_deg": np.asarray(rotation, dtype=float).reshape(B),
        "rotation_bins_correct": np.all(bins == quat_to_bins(quaternions), axis=1),
        "gripper_correct": gripper == np.asarray(gripper_open, dtype=bool).reshape(B),
        "collision_correct": collision == np.asarray(ignore_collisions, dtype=bool).reshape(B),
    }


def summarize(errors: dict[str, np.ndarray]) -> dict[str, float]:
    """Per-sample arrays (possibly concatenated over batches) -> scalar metrics."""
    t, r = errors["translation_error_mm"], errors["rotation_error_deg"]
    if len(t) == 0:
        return {"samples": 0}
    return {
        "samples": int(len(t)),
        "translation_error_mm": float(np.mean(t)),
        "translation_error_median_mm": float(np.median(t)),
        "rotation_error_deg": float(np.mean(r)),
        "rotation_error_median_deg": float(np.median(r)),
        "rotation_bins_accuracy": float(np.mean(errors["rotation_bins_correct"])),
        "gripper_accuracy": float(np.mean(errors["gripper_correct"])),
        "collision_accuracy": float(np.mean(errors["collision_correct"])),
    }


def concatenate(parts: list[dict[str, np.ndarray]]) -> dict[str, np.ndarray]:
    if not parts:
        return {"translation_error_mm": np.zeros(0), "rotation_error_deg": np.zeros(0), "rotation_bins_correct": np.zeros(0, bool),
                "gripper_correct": np.zeros(0, bool), "collision_correct": np.zeros(0, bool)}
    return {k: np.concatenate([p[k] for p in parts]) for k in parts[0]}


@torch.no_grad()
def evaluate(model, batches, renderer, precision: str = "fp32") -> dict[str, float]:
    """model: MVT; batches: iterable of rvt_ros.learning.train.Batch (no augmentation). -> summarize(...)."""
    was_training = model.training
    model.eval()
    parts = []
    try:
        for b in batches:
            out = model(b.views, b.proprio, b.lang, b.lang_mask, precision=precision)
            parts.append(sample_errors(out, renderer, b.positions, b.quaternions, b.gripper_open, b.ignore_collisions))
    finally:
        model.train(was_training)
    return summarize(concatenate(parts))
