"""Self-collision of the Panda on its own collision meshes: exact distances between the convex hulls
of the URDF's collision meshes (pinocchio's geometry model, distances by coal's GJK).

These are the shapes pybullet collides (it takes each mesh's convex hull and grows it by a 1 mm
collision margin), so a clearance of 2 mm between hulls is exactly pybullet's contact. The hulls
enclose the real links, with room to spare in the wrist's concave parts.

Checked pairs: links two or more apart along the chain, counting only links with collision geometry
(the hand follows link7; the two fingers share a place). Neighbours always touch at their joint.

    check = SelfCollision()
    check.clearance_m(q)        # (7,) rad -> smallest hull distance over the pairs, m (< 0: overlap)
    check.colliding(q)          # clearance below min_clearance_m
"""
from __future__ import annotations

import itertools

import numpy as np
import pinocchio as pin

from rvt_ros.core import franka

#: pybullet's contact, in hull distance: it grows every convex hull by 1 mm.
PYBULLET_CONTACT_M = 0.002


class SelfCollision:
    """min_clearance_m: the hull distance (m) below which a configuration counts as self-colliding;
    the default is pybullet's contact, so the planner and the simulator agree."""

    def __init__(self, min_clearance_m: float = PYBULLET_CONTACT_M):
        urdf = str(franka.urdf_path())
        self.min_clearance_m = float(min_clearance_m)
        self.model = pin.buildModelFromUrdf(urdf)
        self.geometry = pin.buildGeomFromUrdf(self.model, urdf, pin.COLLISION, package_dirs=[str(franka.urdf_path().parent)])
        for g in self.geometry.geometryObjects:  # the hull of each mesh, as pybullet collides it
            g.geometry.buildConvexHull(True, "Qt")
            g.geometry = g.geometry.convex
        self.names = [self.model.frames[g.parentFrame].name for g in self.geometry.geometryObjects]
        place = self._chain_places()
        for i, j in itertools.combinations(range(len(self.names)), 2):
            if abs(place[i] - place[j]) >= 2:
                self.geometry.addCollisionPair(pin.CollisionPair(i, j))
        self.pairs = [(self.names[p.first], self.names[p.second]) for p in self.geometry.collisionPairs]
        self.data = self.model.createData()
        self.geometry_data = pin.GeometryData(self.geometry)
        for request in self.geometry_data.collisionRequests:  # a yes/no within the clearance: 5x faster than distances
            request.security_margin = self.min_clearance_m
            request.enable_contact = False
            request.num_max_contacts = 1
        self._finger_index = [self.model.joints[self.model.getJointId(n)].idx_q for n in franka.FINGER_JOINTS]

    def _chain_places(self) -> list[int]:
        """For each geometry: how many links with geometry lie on the chain from the base to it."""
        with_geometry = {g.parentFrame for g in self.geometry.geometryObjects}
        places = []
        for g in self.geometry.geometryObjects:
            frame, count = g.parentFrame, 0
            while frame != 0:
                count += frame in with_geometry
                frame = self.model.frames[frame].parentFrame
            places.append(count)
        return places

    def _full_q(self, q: np.ndarray, finger_m: float) -> np.ndarray:
        full = np.zeros(self.model.nq)
        full[:7] = np.asarray(q, dtype=float).reshape(7)
        full[self._finger_index] = finger_m
        return full

    def clearances_m(self, q: np.ndarray, finger_m: float = franka.FINGER_MAX_M) -> np.ndarray:
        """q (7,) rad, one finger's opening (m) -> hull distance of every pair in `pairs`, (P,) m."""
        pin.computeDistances(self.model, self.data, self.geometry, self.geometry_data, self._full_q(q, finger_m))
        return np.array([r.min_distance for r in self.geometry_data.distanceResults])

    def clearance_m(self, q: np.ndarray, finger_m: float = franka.FINGER_MAX_M) -> float:
        """q (7,) rad -> the smallest hull distance over the checked pairs, m (negative: overlap)."""
        return float(np.min(self.clearances_m(q, finger_m)))

    def colliding(self, q: np.ndarray, finger_m: float = franka.FINGER_MAX_M) -> bool:
        """q (7,) rad -> True when two checked hulls are closer than min_clearance_m."""
        return bool(pin.computeCollisions(self.model, self.data, self.geometry, self.geometry_data, self._full_q(q, finger_m), True))
