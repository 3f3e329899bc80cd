"""Inverse kinematics of the Panda's grasp point with Pinocchio: damped least squares on the SE(3)
log error, seeded restarts, first guesses from a library of configurations, the real Franka limits,
nearest-to-seed choice and a self-collision filter on the links' collision meshes.

    ik = PandaIK()
    q = ik.solve(position, quaternion_xyzw, q_seed)   # (3,) m, (4,) x y z w, (7,) rad -> (7,) rad
    pos, quat = ik.forward(q)                         # tool frame panda_grasptarget in panda_link0
"""
from __future__ import annotations

import math

import eigenpy  # pinocchio's Eigen bindings, installed with pin
import numpy as np
import pinocchio as pin
from scipy.spatial.transform import Rotation

from rvt_ros.control import collision
from rvt_ros.control.self_collision import PYBULLET_CONTACT_M, SelfCollision
from rvt_ros.core import franka


class IKError(RuntimeError):
    """No acceptable joint solution for a pose; `reason` says why (for status messages)."""

    def __init__(self, reason: str):
        super().__init__(reason)
        self.reason = reason


def _se3(position, quaternion_xyzw) -> pin.SE3:
    p = np.asarray(position, dtype=float).reshape(3)
    qt = np.asarray(quaternion_xyzw, dtype=float).reshape(4)
    if not (np.all(np.isfinite(p)) and np.all(np.isfinite(qt))):
        raise IKError("target pose has NaN or infinite values")
    n = np.linalg.norm(qt)
    if n < 1e-6:
        raise IKError("target quaternion has zero length")
    return pin.SE3(quat_matrix(qt / n), p)


def quat_matrix(q: np.ndarray) -> np.ndarray:
    """Unit quaternion (4,) x y z w -> rotation matrix (3,3); scipy's, without its per-call cost."""
    x, y, z, w = q
    return np.array([
        [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
        [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
        [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
    ])


class PandaIK:
    """Pinocchio model of the 7 arm joints (fingers fixed), tool frame panda_grasptarget.

    tol_pos_m / tol_rot_rad: convergence on the position and rotation error.
    restarts: attempts after the seeded one. max_iters: DLS iterations per attempt.
    damping: DLS lambda^2. self_collision_clearance_m: the smallest distance between the links'
    collision hulls a solution may have (see self_collision; the default is pybullet's contact).
    A solution reached by descending from the seed itself is taken at once: DLS follows the branch
    the seed is on, so it does not flip the elbow. Otherwise restarts collect up to max_solutions
    solutions and the one nearest the seed wins. library_size: collision-free configurations drawn
    once (from `seed`, when first needed: `library`) with their tool poses; those whose tool poses
    are nearest the target start the next library_starts descents, then uniform random starts
    (seed: their generator, drawn afresh in every solve(), so an answer never depends on earlier
    calls). Once a solution is found, alternatives are looked for search_after_first more attempts
    (failed descents set the 99th percentile). stall_window, stall_after: when a restart's descent
    is given up (see _descend); when no restart then finds a solution, the restarts run again in
    full, so the shortcut never loses a target (a window of 0 runs every descent in full at once).
    limit_margin_rad: solutions keep this far inside the Franka position limits, so that a spline
    through waypoints on a limit does not overshoot it (the check on a planned trajectory uses the
    limits themselves).
    """

    def __init__(
        self,
        tol_pos_m: float = 1e-5,
        tol_rot_rad: float = 1e-4,
        max_iters: int = 40,
        restarts: int = 30,
        damping: float = 1e-6,
        self_collision: bool = True,
        self_collision_clearance_m: float = PYBULLET_CONTACT_M,
        max_solutions: int = 3,
        seed: int = 0,
        limit_margin_rad: float = 0.01,
        library_size: int = 4096,
        library_starts: int = 16,
        search_after_first: int = 2,
        stall_window: int = 4,
        stall_after: int = 8,
    ):
        full = pin.buildModelFromUrdf(str(franka.urdf_path()))
        lock = [full.getJointId(n) for n in franka.FINGER_JOINTS]
        self.model = pin.buildReducedModel(full, lock, pin.neutral(full))
        self.data = self.model.createData()
        self.tool_id = self.model.getFrameId(franka.TOOL_FRAME)
        self._link_ids = {name: self.model.getFrameId(name) for name in collision.LINKS if "finger" not in name}
        self.q_min = franka.Q_MIN + limit_margin_rad
        self.q_max = franka.Q_MAX - limit_margin_rad
        self.tol_pos_m, self.tol_rot_rad = tol_pos_m, tol_rot_rad
        self.max_iters, self.restarts, self.damping = max_iters, restarts, damping
        self.self_collision = self_collision
        self.self_collision_check = SelfCollision(self_collision_clearance_m)
        self.max_solutions = max_solutions
        self.seed = seed
        self.library_starts, self.search_after_first = library_starts, search_after_first
        self.library_size = library_size
        self.stall_window, self.stall_after = stall_window, stall_after
        if stall_window and stall_after < stall_window:
            raise ValueError(f"stall_after ({stall_after}) must be at least stall_window ({stall_window})")
        self._library: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None

    @property
    def library(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The library (see the class docstring): q (M, 7) rad, tool positions (M, 3) m and rotations
        (M, 3, 3), drawn at the first target the seed does not reach (0.1-0.4 s), not at construction:
        most solvers never need it."""
        if self._library is None:
            self._library = self._make_library(self.library_size)
        return self._library

    def _make_library(self, size: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """size in-limit configurations free of self-collision: q (M, 7) rad, tool positions (M, 3) m
        and rotations (M, 3, 3) in panda_link0."""
        rng = np.random.default_rng(self.seed)
        qs = []
        while len(qs) < size:
            q = rng.uniform(self.q_min, self.q_max)
            if not self._acceptable(q):
                continue
            qs.append(q)
        poses = np.array([self.tool_pose(q) for q in qs]).reshape(-1, 4, 4)
        return np.array(qs).reshape(-1, 7), poses[:, :3, 3], poses[:, :3, :3]

    def _library_nearest(self, target: pin.SE3) -> np.ndarray:
        """The library_starts library configurations whose tool poses are nearest target: position
        distance (m) + 0.1 m per radian of rotation. (K, 7) rad."""
        if self.library_starts <= 0 or self.library_size <= 0:
            return np.zeros((0, 7))
        qs, positions, rotations = self.library
        cos = (np.einsum("mij,ij->m", rotations, target.rotation) - 1.0) / 2.0
        cost = np.linalg.norm(positions - target.translation, axis=1) + 0.1 * np.arccos(np.clip(cos, -1.0, 1.0))
        nearest = np.argpartition(cost, self.library_starts - 1)[: self.library_starts]
        return qs[nearest[np.argsort(cost[nearest])]]

    # ---- forward kinematics -------------------------------------------------------------------
    def forward(self, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """q (7,) rad -> tool position (3,) m and quaternion (4,) x y z w, in panda_link0."""
        pin.framesForwardKinematics(self.model, self.data, np.asarray(q, dtype=float))
        M = self.data.oMf[self.tool_id]
        quat = pin.Quaternion(M.rotation).coeffs()  # x, y, z, w
        return M.translation.copy(), np.array(quat)

    def tool_pose(self, q: np.ndarray) -> np.ndarray:
        """q (7,) rad -> 4x4 pose of panda_grasptarget in panda_link0."""
        pin.framesForwardKinematics(self.model, self.data, np.asarray(q, dtype=float))
        return self.data.oMf[self.tool_id].homogeneous.copy()

    def link_poses(self, q: np.ndarray, finger_m: float = franka.FINGER_MAX_M) -> dict[str, np.ndarray]:
        """q (7,) rad, one finger's opening (m) -> {link: 4x4} for every capsule of collision.LINKS."""
        pin.framesForwardKinematics(self.model, self.data, np.asarray(q, dtype=float))
        out = {name: self.data.oMf[fid].homogeneous for name, fid in self._link_ids.items()}
        out["panda_leftfinger"], out["panda_rightfinger"] = collision.finger_poses(out["panda_hand"], finger_m)
        return out

    def capsules(self, q: np.ndarray, finger_m: float = franka.FINGER_MAX_M):
        """World capsules at q: A (K,3), B (K,3), radii (K,), m (see collision.world_capsules)."""
        return collision.world_capsules(self.link_poses(q, finger_m))

    def self_colliding(self, q: np.ndarray, finger_m: float = franka.FINGER_MAX_M) -> bool:
        """True if two of the links' collision hulls are closer than self_collision_clearance_m at q."""
        return self.self_collision_check.colliding(q, finger_m)

    # ---- inverse kinematics -------------------------------------------------------------------
    def _descend(self, target: pin.SE3, q: np.ndarray, give_up_stalled: bool = False) -> tuple[np.ndarray, bool]:
        """Damped least squares from q (7,) rad towards target, clamped to the joint limits each step
        -> (q (7,) rad, converged). give_up_stalled (restarts only: the seed's own branch is always
        followed to the end): a descent whose error (m + 0.1 m per rad) has not halved over the last
        stall_window iterations, from iteration stall_after on, is given up; stalled on a limit or
        circling, it rarely converges, and every iteration it runs delays the next start."""
        model, data, fid = self.model, self.data, self.tool_id
        damping = self.damping * np.eye(6)
        q_min, q_max, tol_pos, tol_rot = self.q_min, self.q_max, self.tol_pos_m, self.tol_rot_rad
        errors = []
        for k in range(self.max_iters):
            pin.computeJointJacobians(model, data, q)  # runs forward kinematics too
            err = pin.log6(pin.updateFramePlacement(model, data, fid).actInv(target)).vector
            pos, rot = math.hypot(err[0], err[1], err[2]), math.hypot(err[3], err[4], err[5])
            if pos < tol_pos and rot < tol_rot:
                return q, True
            errors.append(pos + 0.1 * rot)
            if give_up_stalled and self.stall_window and k >= self.stall_after and errors[-1] > 0.5 * errors[-1 - self.stall_window]:
                return q, False
            # The local Jacobian stands in for Jlog6 @ J: equal at convergence and cheaper per step.
            J = pin.getFrameJacobian(model, data, fid, pin.LOCAL)
            dq = J.T @ eigenpy.LLT(J @ J.T + damping).solve(err)  # Eigen's Cholesky: half numpy's call cost
            if dq @ dq > 1.0:  # trust region (no joint steps over 1 rad): long steps near singularities overshoot
                dq *= 1.0 / max(1.0, abs(dq).max())
            q = np.minimum(np.maximum(q + dq, q_min), q_max)
        return q, False

    def _acceptable(self, q: np.ndarray) -> bool:
        return not (self.self_collision and self.self_colliding(q))

    def solve(self, position, quaternion_xyzw, q_seed=None) -> np.ndarray:
        """Tool pose (3,) m + (4,) x y z w in panda_link0 -> joints (7,) rad within the Franka limits.

        The seeded attempt comes first; restarts (from the library, then uniform in the limits) add
        solutions, and the one nearest the seed is returned. Raises IKError with the reason.
        """
        target = _se3(position, quaternion_xyzw)
        seed = franka.Q_READY.copy() if q_seed is None else np.asarray(q_seed, dtype=float).reshape(7)
        if not np.all(np.isfinite(seed)):
            raise IKError("IK seed has NaN values")
        seed_in = np.clip(seed, self.q_min, self.q_max)
        q, ok = self._descend(target, seed_in.copy())
        seeded_colliding = ok and not self._acceptable(q)
        if ok and not seeded_colliding:
            return q
        # Restarts giving up stalled descents first; only when those find nothing, every restart in full
        # (so a target the full search solves is never lost to the shortcut).
        for give_up_stalled in (True, False):
            solutions, converged_colliding = self._restarts(target, give_up_stalled)
            if solutions:
                return min(solutions, key=lambda s: float(np.sum((s - seed) ** 2)))
        if converged_colliding or seeded_colliding:
            raise IKError("target pose is reachable only in self-colliding configurations")
        raise IKError("target pose is unreachable within the Franka joint limits")

    def _restarts(self, target: pin.SE3, give_up_stalled: bool) -> tuple[list[np.ndarray], int]:
        """Descents from the library's nearest starts, then uniform ones (see the class docstring)
        -> (acceptable solutions (7,) rad, how many converged into self-collision)."""
        rng = np.random.default_rng(self.seed)  # per call: the same query gets the same answer, whatever came before
        solutions: list[np.ndarray] = []
        converged_colliding, library, first_found = 0, None, 0
        for attempt in range(1, self.restarts + 1):
            if solutions and attempt - first_found > self.search_after_first:
                break  # alternatives to the first solution are looked for a few attempts only
            if attempt - 1 < self.library_starts:
                library = self._library_nearest(target) if library is None else library
                start = library[attempt - 1] if attempt - 1 < len(library) else rng.uniform(self.q_min, self.q_max)
            else:
                start = rng.uniform(self.q_min, self.q_max)
            q, ok = self._descend(target, start.copy(), give_up_stalled)
            if not ok:
                continue
            if not self._acceptable(q):
                converged_colliding += 1
                continue
            solutions.append(q)
            first_found = attempt if len(solutions) == 1 else first_found
            if len(solutions) >= self.max_solutions:
                break
        return solutions, converged_colliding

    def solve_local(self, position, quaternion_xyzw, q_seed, check_self_collision: bool = True) -> np.ndarray:
        """One descent from q_seed, no restarts (dense paths: stays on the seed's branch).

        Same inputs and errors as `solve`; the self-collision filter applies unless the caller
        checks itself (check_self_collision False).
        """
        target = _se3(position, quaternion_xyzw)
        seed = np.clip(np.asarray(q_seed, dtype=float).reshape(7), self.q_min, self.q_max)
        q, ok = self._descend(target, seed.copy())
        if not ok:
            raise IKError("target pose is unreachable from the seed within the Franka joint limits")
        if check_self_collision and not self._acceptable(q):
            raise IKError("target pose is reachable only in self-colliding configurations")
        return q

    def pose_error(self, q: np.ndarray, position, quaternion_xyzw) -> tuple[float, float]:
        """Remaining error of the tool at q against a target: (position m, rotation deg)."""
        p, quat = self.forward(q)
        dp = float(np.linalg.norm(p - np.asarray(position, dtype=float)))
        dr = Rotation.from_quat(quat) * Rotation.from_quat(np.asarray(quaternion_xyzw, dtype=float)).inv()
        return dp, float(np.degrees(dr.magnitude()))
