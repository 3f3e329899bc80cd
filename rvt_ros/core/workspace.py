"""The workspace cube and the geometry of RVT's five orthographic views.

Every view looks at the cube from outside, through one face. Pixel (col, row) integers are pixel
centres: along an image axis with n = image_size pixels, pixel k covers [lo + k*d, lo + (k+1)*d)
of the cube's extent on that axis (d = size/n), or the mirror of it when the axis is flipped.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

X, Y, Z = 0, 1, 2


@dataclass(frozen=True)
class View:
    """One orthographic view: which world axis (and sign) runs along image columns, image rows
    and the viewing direction. sign +1: the pixel/depth coordinate grows with the world coordinate."""

    name: str
    col_axis: int
    col_sign: int
    row_axis: int
    row_sign: int
    depth_axis: int
    depth_sign: int


#: The five views, in the order of every (V, ...) tensor: top, front, back, left, right.
#: A person at the camera sees world "up" (+z) at the top of the side views; the top view has +x
#: (forward, away from the robot) at the top of the image and +y (robot's left) to the left.
VIEWS: tuple[View, ...] = (
    View("top", col_axis=Y, col_sign=-1, row_axis=X, row_sign=-1, depth_axis=Z, depth_sign=-1),
    View("front", col_axis=Y, col_sign=+1, row_axis=Z, row_sign=-1, depth_axis=X, depth_sign=-1),
    View("back", col_axis=Y, col_sign=-1, row_axis=Z, row_sign=-1, depth_axis=X, depth_sign=+1),
    View("left", col_axis=X, col_sign=-1, row_axis=Z, row_sign=-1, depth_axis=Y, depth_sign=-1),
    View("right", col_axis=X, col_sign=+1, row_axis=Z, row_sign=-1, depth_axis=Y, depth_sign=+1),
)
VIEW_NAMES = tuple(v.name for v in VIEWS)


@dataclass(frozen=True)
class Workspace:
    """Axis-aligned cube around the robot's task space.

    center: (x, y, z) in panda_link0, metres. size: edge length, metres. Points outside are dropped.
    """

    center: tuple[float, float, float]
    size: float

    def __post_init__(self):
        object.__setattr__(self, "center", tuple(float(c) for c in self.center))
        object.__setattr__(self, "size", float(self.size))
        if not self.size > 0:
            raise ValueError(f"workspace size must be > 0 m, got {self.size}")

    @classmethod
    def sim_table(cls) -> "Workspace":
        """Default cube for the sim table: 0.65 m across, its bottom face 1 cm below the table top
        (table top at z = 0 in panda_link0), centred over the task area in front of the robot so
        the robot base (x < 0.2 m) stays outside."""
        return cls(center=(0.55, 0.0, 0.315), size=0.65)

    @property
    def lower(self) -> np.ndarray:
        return np.asarray(self.center) - self.size / 2

    @property
    def upper(self) -> np.ndarray:
        return np.asarray(self.center) + self.size / 2

    def contains(self, points: np.ndarray, margin_m: float = 0.0) -> np.ndarray:
        """(N, 3) metres -> (N,) bool: inside the cube grown by margin_m (NaN is outside)."""
        p = np.asarray(points, dtype=float)
        return np.all((p >= self.lower - margin_m) & (p <= self.upper + margin_m), axis=-1)

    def to_dict(self) -> dict:
        return {"center": list(self.center), "size": self.size}

    @classmethod
    def from_dict(cls, d: dict) -> "Workspace":
        return cls(center=tuple(d["center"]), size=float(d["size"]))
