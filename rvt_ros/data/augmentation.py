"""SE(3) augmentation of a keyframe sample before rendering (paper, "Training details"; as PerAct):
a random translation of up to +-translation_m per axis and a random rotation of up to +-yaw_deg about
the vertical axis through the workspace centre, applied rigidly to the cloud and the target action.

    rng = np.random.default_rng(seed)
    out = augment(points, position, quaternion, workspace, rng)   # AugmentationConfig() = the paper's
    out.points (N, 3) float32 torch (on points' device), out.position (3,), out.quaternion (4,) x y z w

Rules:
- the target position stays inside the workspace cube (shrunk by margin_m): a transform that would
  push it out is resampled, up to max_tries; after that the last translation is clipped per axis;
- the orientation is turned with the cloud (world-frame yaw: extrinsic xyz yaw + angle), then
  yaw-canonicalized again (rvt_ros.policy.rotation.canonicalize_yaw: the gripper's 180-degree symmetry);
- except while the gripper holds what it grasped (`held`, with follow_held_yaw): the held object
  turns with the wrist, so of the two symmetric poses the label is the one nearest the pose before
  it. A lever grasped at -15 degrees and turned by -60, augmented by -30, is labelled -105, not +75
  (a turn of +120 the other way);
- cloud points pushed out of the cube are left for the renderer to drop (it crops to the cube).
Gripper, collision flag, command and proprio are not touched.
"""
from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np
import torch

from rvt_ros.core.workspace import Workspace
from rvt_ros.policy.rotation import canonicalize_yaw, flip_about_tool_z, geodesic_deg, scipy_rotation


@dataclass(frozen=True)
class AugmentationConfig:
    """translation_m: half-range of the uniform per-axis translation (m); yaw_deg: half-range of the
    uniform rotation about the vertical axis through the workspace centre (degrees); margin_m: how far
    inside the cube the target must stay; max_tries: resamples before clipping; follow_held_yaw:
    label held moves by continuity (see the module docstring; False canonicalizes every label, the
    rule the shipped model was trained with)."""

    translation_m: float = 0.125
    yaw_deg: float = 45.0
    margin_m: float = 0.0
    max_tries: int = 10
    follow_held_yaw: bool = True

    def __post_init__(self):
        if self.translation_m < 0 or self.yaw_deg < 0 or self.margin_m < 0 or self.max_tries < 1:
            raise ValueError(f"invalid augmentation config {self}")

    @property
    def enabled(self) -> bool:
        return self.translation_m > 0 or self.yaw_deg > 0

    def to_dict(self) -> dict:
        return asdict(self)

    @classmethod
    def none(cls) -> "AugmentationConfig":
        return cls(translation_m=0.0, yaw_deg=0.0)


@dataclass
class Augmented:
    points: torch.Tensor  # (N, 3) float32, metres
    position: np.ndarray  # (3,) float64, metres, inside the workspace
    quaternion: np.ndarray  # (4,) x y z w, the label (see `label`), w >= 0
    translation_m: np.ndarray  # (3,) the applied translation
    yaw_deg: float  # the applied rotation about the vertical axis through the workspace centre
    clipped: bool  # True when the translation had to be clipped to keep the target inside


def yaw_matrix(yaw_deg: float) -> np.ndarray:
    """(3, 3) rotation about +z by yaw_deg."""
    a = np.radians(yaw_deg)
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def transform_points(points, translation_m, yaw_deg: float, center) -> torch.Tensor:
    """p -> Rz(yaw) (p - center) + center + translation. points (N, 3) array/tensor -> float32 tensor."""
    p = torch.as_tensor(points, dtype=torch.float32)
    R = torch.as_tensor(yaw_matrix(yaw_deg), dtype=torch.float32, device=p.device)
    c = torch.as_tensor(np.asarray(center, dtype=np.float64), dtype=torch.float32, device=p.device)
    t = torch.as_tensor(np.asarray(translation_m, dtype=np.float64), dtype=torch.float32, device=p.device)
    return (p - c) @ R.T + c + t


def turned(quaternion_xyzw, yaw_deg: float) -> np.ndarray:
    """Orientation turned about the world vertical axis by yaw_deg (world frame: Rz * R), w >= 0."""
    Rotation = scipy_rotation()
    q = (Rotation.from_euler("z", yaw_deg, degrees=True) * Rotation.from_quat(np.asarray(quaternion_xyzw, dtype=float))).as_quat()
    return -q if q[3] < 0 else q


def rotate_quaternion(quaternion_xyzw, yaw_deg: float) -> np.ndarray:
    """Orientation turned about the world vertical axis by yaw_deg, canonicalized."""
    return canonicalize_yaw(turned(quaternion_xyzw, yaw_deg))


def held_label(held, quaternion_xyzw, yaw_deg: float) -> np.ndarray:
    """The label of a move made holding a grasped object, every orientation turned by yaw_deg.

    held (K, 4) x y z w: the grasp keyframe's orientation, then those of the keyframes decided while
    holding since, oldest first; quaternion_xyzw (4,): the move's own target. The grasp is
    canonicalized (either pose grasps alike); each later orientation, the target last, is the one
    of its two gripper-symmetric poses nearest the one before. -> (4,), w >= 0."""
    pose = rotate_quaternion(held[0], yaw_deg)
    for q in [*held[1:], quaternion_xyzw]:
        q = turned(q, yaw_deg)
        flipped = flip_about_tool_z(q)
        pose = flipped if geodesic_deg(flipped, pose) < geodesic_deg(q, pose) else q
    return -pose if pose[3] < 0 else pose


def label(quaternion_xyzw, yaw_deg: float, held=(), config: AugmentationConfig = AugmentationConfig()) -> np.ndarray:
    """The training label of a target orientation under a yaw of yaw_deg (0: none): held_label
    while holding (with config.follow_held_yaw), else canonicalized. -> (4,) x y z w, w >= 0."""
    if len(held) and config.follow_held_yaw:
        return held_label(held, quaternion_xyzw, yaw_deg)
    return rotate_quaternion(quaternion_xyzw, yaw_deg) if yaw_deg else canonicalize_yaw(np.asarray(quaternion_xyzw, dtype=float))


def augment(points, position, quaternion, workspace: Workspace, rng: np.random.Generator,
            config: AugmentationConfig = AugmentationConfig(), held=()) -> Augmented:
    """One random rigid transform of cloud + action (see the module docstring).

    points (N, 3) m (numpy or torch), position (3,) m, quaternion (4,) x y z w, rng: numpy Generator
    (the only randomness: the same generator state gives the same result); held (K, 4): see
    held_label (empty: the gripper holds nothing)."""
    center = np.asarray(workspace.center, dtype=float)
    lo, hi = workspace.lower + config.margin_m, workspace.upper - config.margin_m
    position = np.asarray(position, dtype=float)
    translation, yaw, clipped = np.zeros(3), 0.0, False
    if config.enabled:
        for _ in range(config.max_tries):
            translation = rng.uniform(-config.translation_m, config.translation_m, 3)
            yaw = float(rng.uniform(-config.yaw_deg, config.yaw_deg))
            moved = yaw_matrix(yaw) @ (position - center) + center + translation
            if np.all((moved >= lo) & (moved <= hi)):
                break
        else:
            rotated = yaw_matrix(yaw) @ (position - center) + center
            translation = np.clip(rotated + translation, lo, hi) - rotated
            clipped = True
    new_position = yaw_matrix(yaw) @ (position - center) + center + translation
    return Augmented(
        points=transform_points(points, translation, yaw, center),
        position=new_position,
        quaternion=label(quaternion, yaw, held, config),
        translation_m=translation,
        yaw_deg=yaw,
        clipped=clipped,
    )
