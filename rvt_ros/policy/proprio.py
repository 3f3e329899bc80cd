"""The proprioceptive input of the policy: its one definition (docs/architecture.md, "Proprio").

proprio = [gripper_open, finger_1_m, finger_2_m, step]
  gripper_open: 1.0 if the last *commanded* gripper state is open, else 0.0 (not the measured width,
                so a grasp that stalls on an object still reads "closed");
  finger_1_m, finger_2_m: the two Panda finger joint positions, metres (0 .. 0.04 each);
  step: (1 - k / (max_steps - 1)) * 2 - 1 where k = keyframes executed so far: +1 at the first
        keyframe, -1 at the last allowed one.
"""
from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np

from rvt_ros.core.limits import MAX_STEPS

PROPRIO_DIM = 4
FIELDS = ("gripper_open", "finger_1_m", "finger_2_m", "step")


@dataclass(frozen=True)
class ProprioSpec:
    """How proprio is built; travels with checkpoints so serving builds it exactly like training."""

    max_steps: int = MAX_STEPS
    fields: tuple[str, ...] = FIELDS

    def __post_init__(self):
        if self.max_steps < 2:
            raise ValueError(f"max_steps must be >= 2, got {self.max_steps}")
        object.__setattr__(self, "fields", tuple(self.fields))
        if self.fields != FIELDS:
            raise ValueError(f"unknown proprio definition {self.fields}; this code builds {FIELDS}")

    @property
    def dim(self) -> int:
        return len(self.fields)

    def build(self, gripper_open: bool, finger_positions_m, step: int) -> np.ndarray:
        return make_proprio(gripper_open, finger_positions_m, step, self.max_steps)

    def to_config(self) -> dict:
        d = asdict(self)
        d["fields"] = list(self.fields)
        return d

    @classmethod
    def from_config(cls, d: dict) -> "ProprioSpec":
        return cls(max_steps=int(d["max_steps"]), fields=tuple(d.get("fields", FIELDS)))


def step_feature(step: int, max_steps: int) -> float:
    """(1 - k/(max_steps-1))*2 - 1 for k keyframes executed (clipped to [-1, 1])."""
    if step < 0:
        raise ValueError(f"step must be >= 0, got {step}")
    return float(np.clip((1.0 - step / (max_steps - 1)) * 2.0 - 1.0, -1.0, 1.0))


def make_proprio(gripper_open: bool, finger_positions_m, step: int, max_steps: int) -> np.ndarray:
    """-> float32 (4,): [gripper_open, finger_1_m, finger_2_m, step feature]."""
    fingers = np.asarray(finger_positions_m, dtype=float).reshape(-1)
    if fingers.shape != (2,) or not np.all(np.isfinite(fingers)):
        raise ValueError(f"expected 2 finite finger positions in metres, got {finger_positions_m!r}")
    return np.array(
        [1.0 if gripper_open else 0.0, fingers[0], fingers[1], step_feature(step, max_steps)], dtype=np.float32
    )
