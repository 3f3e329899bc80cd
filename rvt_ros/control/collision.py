"""A capsule model of the Panda, for checks against a sensed point cloud (self-collision uses the
meshes themselves: self_collision).

Each link is one capsule (a segment a-b in the link frame plus a radius), fitted once to the
surface of pybullet_data's franka_panda collision meshes (the smallest-volume capsule along the
mesh's principal axis that encloses points sampled densely on its triangles). The fit is
conservative: every collision-mesh point lies inside its capsule.

Inputs are link placements (4x4 homogeneous, panda_link0 frame) computed by `PandaIK.link_poses`;
this module does no kinematics of its own, so it stays a small, testable piece of geometry.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial import cKDTree


@dataclass(frozen=True)
class Capsule:
    """A segment a-b (m, in `link`'s frame) swept by a sphere of radius_m."""

    link: str
    a: tuple[float, float, float]
    b: tuple[float, float, float]
    radius_m: float


#: Fitted to meshes/collision/*.obj of pybullet_data/franka_panda (see module docstring).
#: The fingers' capsules are in the finger frames, which `finger_poses` computes from the hand.
PANDA_CAPSULES: tuple[Capsule, ...] = (
    Capsule("panda_link0", (-0.031, -0.002, 0.065), (-0.059, -0.001, 0.053), 0.121),
    Capsule("panda_link1", (-0.004, -0.001, -0.123), (-0.001, -0.063, -0.031), 0.106),
    Capsule("panda_link2", (0.0, -0.027, 0.066), (0.0, -0.129, 0.0), 0.105),
    Capsule("panda_link3", (0.070, 0.057, -0.005), (-0.008, -0.005, -0.063), 0.089),
    Capsule("panda_link4", (-0.011, 0.006, 0.057), (-0.091, 0.067, -0.005), 0.089),
    Capsule("panda_link5", (0.0, 0.091, -0.012), (-0.004, -0.005, -0.215), 0.097),
    Capsule("panda_link6", (0.049, 0.012, 0.014), (0.049, 0.012, 0.014), 0.106),
    Capsule("panda_link7", (-0.004, -0.005, 0.082), (0.029, 0.029, 0.084), 0.054),
    Capsule("panda_hand", (0.0, -0.082, 0.021), (0.001, 0.078, 0.025), 0.048),
    Capsule("panda_leftfinger", (0.0, 0.017, 0.008), (-0.001, 0.009, 0.046), 0.019),
    Capsule("panda_rightfinger", (0.0, 0.017, 0.008), (-0.001, 0.009, 0.046), 0.019),
)
LINKS = tuple(c.link for c in PANDA_CAPSULES)

#: Finger joint origin in the hand frame (URDF panda_finger_joint1/2), m.
_FINGER_ORIGIN_Z_M = 0.0584


def finger_poses(hand: np.ndarray, finger_m: float) -> tuple[np.ndarray, np.ndarray]:
    """Left and right finger frames (4x4) from the hand frame (4x4) and one finger's opening (m).

    Left slides along +y of the hand, right along -y and is turned by pi about z (as in the URDF).
    """
    left = hand.copy()
    left[:3, 3] = hand[:3, 3] + hand[:3, :3] @ np.array([0.0, finger_m, _FINGER_ORIGIN_Z_M])
    right = hand.copy()
    right[:3, :3] = hand[:3, :3] @ np.diag([-1.0, -1.0, 1.0])
    right[:3, 3] = hand[:3, 3] + hand[:3, :3] @ np.array([0.0, -finger_m, _FINGER_ORIGIN_Z_M])
    return left, right


_A_LOCAL = np.array([c.a for c in PANDA_CAPSULES])
_B_LOCAL = np.array([c.b for c in PANDA_CAPSULES])
RADII_M = np.array([c.radius_m for c in PANDA_CAPSULES])


def world_capsules(link_poses: dict[str, np.ndarray]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """{link name: 4x4} -> segment ends A (K,3), B (K,3) in panda_link0 and radii (K,), m.

    `link_poses` must hold every link in LINKS (PandaIK.link_poses provides them).
    """
    T = np.stack([link_poses[name] for name in LINKS])  # (K,4,4)
    A = np.einsum("kij,kj->ki", T[:, :3, :3], _A_LOCAL) + T[:, :3, 3]
    B = np.einsum("kij,kj->ki", T[:, :3, :3], _B_LOCAL) + T[:, :3, 3]
    return A, B, RADII_M.copy()


def point_capsule_distance(points: np.ndarray, A: np.ndarray, B: np.ndarray, R: np.ndarray) -> np.ndarray:
    """Signed distance of each point (N,3) to each capsule (K): (N,K), m (negative = inside)."""
    ab = B - A  # (K,3)
    L2 = np.maximum(np.einsum("kj,kj->k", ab, ab), 1e-12)
    ap = points[:, None, :] - A[None, :, :]  # (N,K,3)
    t = np.clip(np.einsum("nkj,kj->nk", ap, ab) / L2, 0.0, 1.0)
    closest = A[None] + t[..., None] * ab[None]
    return np.linalg.norm(points[:, None, :] - closest, axis=2) - R[None, :]


def points_near_robot(points: np.ndarray, A: np.ndarray, B: np.ndarray, R: np.ndarray, margin_m: float) -> np.ndarray:
    """(N,3) -> (N,) bool: within margin_m of any capsule (the robot's own points in a cloud)."""
    if len(points) == 0:
        return np.zeros(0, dtype=bool)
    return np.min(point_capsule_distance(points, A, B, R), axis=1) < margin_m


class ObstacleCloud:
    """Sensed points (N,3) m as obstacles: voxel down-sampled, in a KD-tree, for capsule queries.

    Capsules are tested as chains of spheres along their segments (spacing <= radius/2, each
    sphere grown to cover the gaps), so one nearest-neighbour query answers a whole configuration.
    """

    def __init__(self, points: np.ndarray, voxel_m: float = 0.01):
        p = np.asarray(points, dtype=float).reshape(-1, 3)
        p = p[np.all(np.isfinite(p), axis=1)]
        if len(p) and voxel_m > 0:
            # the first point of each voxel, in input order; one flat key per voxel (np.unique on
            # rows is several times slower, and this runs once per planned action)
            keys = np.floor(p / voxel_m).astype(np.int64)
            keys -= keys.min(axis=0)
            flat = np.ravel_multi_index(keys.T, keys.max(axis=0) + 1)
            _, first = np.unique(flat, return_index=True)
            p = p[np.sort(first)]
        self.points = p
        self._tree = cKDTree(p) if len(p) else None

    def __len__(self) -> int:
        return len(self.points)

    def clearance_m(self, A: np.ndarray, B: np.ndarray, R: np.ndarray, links: np.ndarray | None = None,
                    up_to_m: float = np.inf) -> float:
        """Smallest (point distance - capsule radius) over the capsules, m: A, B (K,3) for one
        configuration or (M,K,3) for M of them (one query for a whole trajectory), R (K,);
        `links` selects a subset of the K capsules.

        Negative means a point lies inside a capsule. +inf with no points. With up_to_m, a result
        above up_to_m only means "more than up_to_m" (+inf, or a value that happened to be found):
        the bounded search is several times faster, and a collision check needs no more.
        """
        if self._tree is None:
            return float("inf")
        A = np.asarray(A, dtype=float).reshape(-1, len(R), 3)
        B = np.asarray(B, dtype=float).reshape(-1, len(R), 3)
        R = np.asarray(R, dtype=float)
        if links is not None:
            A, B, R = A[:, links], B[:, links], R[links]
        # Capsules are rigid in their links, so one configuration gives every chain's layout.
        length = np.linalg.norm(B[0] - A[0], axis=1)  # (K,)
        n = np.maximum(1, np.ceil(length / (0.5 * R)).astype(int))
        capsule = np.repeat(np.arange(len(R)), n + 1)  # (S,) the capsule of each sphere
        t = np.concatenate([np.linspace(0.0, 1.0, k + 1) for k in n])  # (S,)
        # a sphere of radius sqrt(r^2 + (h/2)^2) covers the capsule between neighbours h apart
        radii = np.hypot(R, 0.5 * length / n)[capsule]  # (S,)
        centres = A[:, capsule] + t[None, :, None] * (B - A)[:, capsule]  # (M,S,3)
        d, _ = self._tree.query(centres.reshape(-1, 3), k=1, distance_upper_bound=up_to_m + radii.max())
        return float(np.min(d.reshape(len(A), -1) - radii))

    def nearest_m(self, points: np.ndarray, up_to_m: float = np.inf) -> float:
        """Smallest distance (m) from any of points (M,3) to the obstacles; +inf with none, and
        +inf when it exceeds up_to_m (as in clearance_m)."""
        if self._tree is None or len(points) == 0:
            return float("inf")
        d, _ = self._tree.query(np.asarray(points, dtype=float), k=1, distance_upper_bound=up_to_m)
        return float(np.min(d))

    def without(self, mask: np.ndarray) -> "ObstacleCloud":
        """A copy without the points where mask (N,) is True (already down-sampled)."""
        out = ObstacleCloud(np.zeros((0, 3)))
        out.points = self.points[~np.asarray(mask, dtype=bool)]
        if len(out.points):
            out._tree = cKDTree(out.points)
        return out
