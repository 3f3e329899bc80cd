"""Camera calibration for real robots: extrinsics in YAML, hand-eye composition, joint interpolation
and an AX = XB hand-eye solver (Park & Martin 1994). No ROS here; camera_pose_node is the adapter.

A camera is either fixed (its pose is panda_link0 <- <name>_optical_frame) or rides on the hand
(its mount is panda_hand <- <name>_optical_frame, the hand-eye transform; the pose at time t is
FK(q(t)) of panda_hand composed with the mount). The calibration file (YAML)::

    # rvt_ros camera calibration: all transforms parent <- <camera>_optical_frame (z forward,
    # x right, y down), metres, quaternion x y z w
    cameras:
      front:
        parent: panda_link0          # a fixed camera
        translation: [1.25, 0.0, 0.75]
        rotation_xyzw: [0.0, 0.0, 0.0, 1.0]
      wrist:
        parent: panda_hand           # a wrist camera: the hand-eye transform
        translation: [0.06, 0.0, 0.02]
        rotation_xyzw: [0.0, 0.0, 0.0, 1.0]

    from rvt_ros.perception.calibration import load_calibration, save_calibration
    cams = load_calibration("calib.yaml")        # {name: CameraExtrinsic}
    cams["front"].matrix                         # (4, 4) parent <- optical

Solving (see solve_hand_eye, or the command
`python -m rvt_ros.perception.calibration STATIONS.yaml --camera NAME --mode MODE --out calib.yaml`,
stations format in load_stations): record N >= 3 robot poses (base <- hand from FK) and, at each, the
pose of a calibration target in the camera (camera <- target, e.g. from a checkerboard / ArUco
board detector of your choice). eye_in_hand gives panda_hand <- optical; eye_to_hand (the target
held in the gripper, the camera fixed) gives panda_link0 <- optical.
"""
from __future__ import annotations

import argparse
from bisect import bisect_left
from collections import deque
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import yaml
from scipy.spatial.transform import Rotation, Slerp

from rvt_ros.core.franka import BASE_FRAME, HAND_FRAME
from rvt_ros.core.transforms import invert, matrix_pose, pose_matrix
from rvt_ros.sim.camera import DEFAULT_CAMERAS

PARENTS = (BASE_FRAME, HAND_FRAME)


def transform_distance(A: np.ndarray, B: np.ndarray) -> tuple[float, float]:
    """(translation difference m, rotation difference deg) between two (4, 4) transforms."""
    dt = float(np.linalg.norm(A[:3, 3] - B[:3, 3]))
    dr = float(np.degrees(Rotation.from_matrix(A[:3, :3].T @ B[:3, :3]).magnitude()))
    return dt, dr


# ------------------------------------------------------------------------------------ the file
@dataclass
class CameraExtrinsic:
    """One camera's calibration: `matrix` (4, 4) is parent <- <name>_optical_frame; parent is
    panda_link0 (fixed camera) or panda_hand (wrist camera, the hand-eye transform)."""

    name: str
    parent: str
    matrix: np.ndarray

    def __post_init__(self):
        if self.parent not in PARENTS:
            raise ValueError(f"camera {self.name!r}: parent {self.parent!r} not one of {PARENTS}")
        self.matrix = np.asarray(self.matrix, dtype=float).reshape(4, 4)
        R = self.matrix[:3, :3]
        if not (np.allclose(R.T @ R, np.eye(3), atol=1e-5) and np.isclose(np.linalg.det(R), 1.0, atol=1e-5)):
            raise ValueError(f"camera {self.name!r}: the rotation is not a proper rotation matrix")

    @property
    def fixed(self) -> bool:
        return self.parent == BASE_FRAME

    @classmethod
    def from_dict(cls, name: str, d: dict) -> "CameraExtrinsic":
        if not isinstance(d, dict):
            raise ValueError(f"camera {name!r}: needs a mapping with parent, translation, rotation_xyzw")
        unknown = set(d) - {"parent", "translation", "rotation_xyzw", "comment"}
        if unknown:
            raise ValueError(f"camera {name!r}: unknown keys {sorted(unknown)}")
        t, q = d.get("translation"), d.get("rotation_xyzw", [0.0, 0.0, 0.0, 1.0])
        if t is None or len(t) != 3 or len(q) != 4:
            raise ValueError(f"camera {name!r}: translation needs 3 numbers and rotation_xyzw 4")
        q = np.asarray(q, dtype=float)
        if not np.isclose(np.linalg.norm(q), 1.0, atol=1e-3):
            raise ValueError(f"camera {name!r}: rotation_xyzw {q.tolist()} is not a unit quaternion")
        return cls(name, str(d.get("parent", BASE_FRAME)), pose_matrix(t, q))

    def to_dict(self) -> dict:
        t, q = matrix_pose(self.matrix)
        return {"parent": self.parent, "translation": [round(float(v), 9) for v in t],
                "rotation_xyzw": [round(float(v), 9) for v in q]}


def parse_calibration(data: dict, where: str = "calibration") -> dict[str, CameraExtrinsic]:
    """The YAML's content (a dict with `cameras`) -> {name: CameraExtrinsic}; ValueError with a reason."""
    if not isinstance(data, dict) or not isinstance(data.get("cameras"), dict) or not data["cameras"]:
        raise ValueError(f"{where}: needs a non-empty mapping `cameras: {{name: {{parent, translation, rotation_xyzw}}}}`")
    try:
        return {str(n): CameraExtrinsic.from_dict(str(n), d) for n, d in data["cameras"].items()}
    except (TypeError, ValueError) as e:
        raise ValueError(f"{where}: {e}") from None


def load_calibration(path: str | Path) -> dict[str, CameraExtrinsic]:
    """Read a calibration YAML file (format in the module docstring)."""
    path = Path(path)
    if not path.is_file():
        raise ValueError(f"calibration file {str(path)!r} does not exist")
    try:
        data = yaml.safe_load(path.read_text())
    except yaml.YAMLError as e:
        raise ValueError(f"calibration file {str(path)!r} is not YAML: {e}") from None
    return parse_calibration(data, where=str(path))


def save_calibration(path: str | Path, cameras) -> None:
    """Write {name: CameraExtrinsic} (or a list of them) as a calibration YAML file."""
    cams = cameras.values() if isinstance(cameras, dict) else cameras
    text = ("# rvt_ros camera calibration: parent <- <camera>_optical_frame (z forward, x right, y down),\n"
            "# metres, quaternion x y z w. parent panda_link0: fixed camera; panda_hand: hand-eye mount.\n")
    text += yaml.safe_dump({"cameras": {c.name: c.to_dict() for c in cams}}, sort_keys=False, default_flow_style=None)
    Path(path).write_text(text)


def sim_calibration(names=("front", "left_shoulder", "right_shoulder", "wrist")) -> dict[str, CameraExtrinsic]:
    """The simulated rig (rvt_ros.sim.camera.DEFAULT_CAMERAS) as a calibration: a ground truth for
    tests and a template file for a real rig."""
    out = {}
    for n in names:
        spec = DEFAULT_CAMERAS[n]
        if spec.link is None:
            out[n] = CameraExtrinsic(n, BASE_FRAME, np.array(spec.fixed_pose))
        else:
            out[n] = CameraExtrinsic(n, spec.link, np.array(spec.mount))
    return out


# ------------------------------------------------------------------------------------ wrist poses
def wrist_camera_pose(base_T_hand: np.ndarray, hand_T_optical: np.ndarray) -> np.ndarray:
    """(4, 4) panda_link0 <- optical of a hand-mounted camera: FK of panda_hand times the mount."""
    return np.asarray(base_T_hand, dtype=float) @ np.asarray(hand_T_optical, dtype=float)


class JointHistory:
    """Recent joint positions by stamp, for looking the arm up at an image's stamp.

    add(stamp_s, q (7,) rad); at(stamp_s) -> q linearly interpolated between the two bracketing
    samples, the sample itself on an exact stamp match, or None when the stamp is outside the
    history (older than the oldest sample, or newer than the newest: wait for the next one).
    `max_gap_s`: two bracketing samples further apart than this are not interpolated (a dropout).
    """

    def __init__(self, keep_s: float = 2.0, max_gap_s: float = 0.1):
        self.keep_s = float(keep_s)
        self.max_gap_s = float(max_gap_s)
        self.stamps: deque[float] = deque()
        self.positions: deque[np.ndarray] = deque()

    def add(self, stamp_s: float, q) -> None:
        stamp_s = float(stamp_s)
        if self.stamps and stamp_s < self.stamps[-1]:
            if stamp_s < self.stamps[-1] - self.keep_s:  # the clock jumped back (a sim reset): start over
                self.stamps.clear(), self.positions.clear()
            else:
                return  # out of order: keep the history monotonic
        if self.stamps and stamp_s == self.stamps[-1]:
            self.positions[-1] = np.asarray(q, dtype=float)
            return
        self.stamps.append(stamp_s)
        self.positions.append(np.asarray(q, dtype=float))
        while self.stamps and self.stamps[0] < stamp_s - self.keep_s:
            self.stamps.popleft(), self.positions.popleft()

    @property
    def newest_s(self) -> float | None:
        return self.stamps[-1] if self.stamps else None

    def at(self, stamp_s: float) -> np.ndarray | None:
        if not self.stamps or stamp_s < self.stamps[0] - 1e-9 or stamp_s > self.stamps[-1] + 1e-9:
            return None
        stamps = list(self.stamps)
        i = bisect_left(stamps, stamp_s - 1e-9)
        if abs(stamps[i] - stamp_s) <= 1e-9:
            return self.positions[i].copy()
        t0, t1 = stamps[i - 1], stamps[i]
        if t1 - t0 > self.max_gap_s:
            return None
        w = (stamp_s - t0) / (t1 - t0)
        return (1.0 - w) * self.positions[i - 1] + w * self.positions[i]


def interpolate_pose(T0: np.ndarray, t0: float, T1: np.ndarray, t1: float, t: float) -> np.ndarray:
    """Pose at t between (T0 at t0) and (T1 at t1): linear translation, slerp rotation."""
    w = 0.0 if t1 == t0 else float(np.clip((t - t0) / (t1 - t0), 0.0, 1.0))
    out = np.eye(4)
    out[:3, 3] = (1 - w) * T0[:3, 3] + w * T1[:3, 3]
    out[:3, :3] = Slerp([0.0, 1.0], Rotation.from_matrix([T0[:3, :3], T1[:3, :3]]))(w).as_matrix()
    return out


# ------------------------------------------------------------------------------------ AX = XB
def solve_ax_xb(A: list[np.ndarray], B: list[np.ndarray]) -> np.ndarray:
    """Least-squares X (4, 4) with A_i X = X B_i (Park & Martin 1994): the rotation from the
    motions' rotation axes (log map) by an SVD (Kabsch), then the translation by linear least
    squares over (R_Ai - I) t = R_X t_Bi - t_Ai. Needs >= 2 motions with non-parallel axes."""
    if len(A) != len(B) or len(A) < 2:
        raise ValueError(f"need >= 2 motion pairs, got {len(A)} and {len(B)}")
    alpha = np.array([Rotation.from_matrix(a[:3, :3]).as_rotvec() for a in A])
    beta = np.array([Rotation.from_matrix(b[:3, :3]).as_rotvec() for b in B])
    if np.linalg.matrix_rank(alpha, tol=1e-3) < 2:
        raise ValueError("the robot motions rotate about (nearly) one axis only: rotate the hand about at least two different axes")
    # R_A = R_X R_B R_X^T  =>  alpha_i = R_X beta_i
    H = beta.T @ alpha
    U, _, Vt = np.linalg.svd(H)
    D = np.diag([1.0, 1.0, np.sign(np.linalg.det(Vt.T @ U.T))])
    R = Vt.T @ D @ U.T
    C = np.concatenate([a[:3, :3] - np.eye(3) for a in A])
    d = np.concatenate([R @ b[:3, 3] - a[:3, 3] for a, b in zip(A, B)])
    t, *_ = np.linalg.lstsq(C, d, rcond=None)
    X = np.eye(4)
    X[:3, :3], X[:3, 3] = R, t
    return X


def solve_hand_eye(base_T_hand: list[np.ndarray], camera_T_target: list[np.ndarray], mode: str = "eye_in_hand") -> np.ndarray:
    """Hand-eye calibration from N >= 3 stations.

    base_T_hand: N (4, 4) panda_link0 <- panda_hand (FK of the measured joints);
    camera_T_target: N (4, 4) optical <- target (the detector's target pose in the camera).
    mode "eye_in_hand": the camera on the hand, the target fixed in the world -> panda_hand <- optical.
    mode "eye_to_hand": the camera fixed, the target held by the hand -> panda_link0 <- optical.
    Motions are taken between consecutive stations and between each station and the first.
    """
    H = [np.asarray(h, dtype=float) for h in base_T_hand]
    C = [np.asarray(c, dtype=float) for c in camera_T_target]
    if len(H) != len(C) or len(H) < 3:
        raise ValueError(f"need >= 3 stations with both poses, got {len(H)} and {len(C)}")
    pairs = [(i, i + 1) for i in range(len(H) - 1)] + [(0, j) for j in range(2, len(H))]
    A, B = [], []
    for i, j in pairs:
        if mode == "eye_in_hand":  # H_i X C_i = H_j X C_j
            A.append(invert(H[j]) @ H[i])
            B.append(C[j] @ invert(C[i]))
        elif mode == "eye_to_hand":  # X C_i = H_i Y  =>  (H_i H_j^-1) X = X (C_i C_j^-1)
            A.append(H[i] @ invert(H[j]))
            B.append(C[i] @ invert(C[j]))
        else:
            raise ValueError(f"mode {mode!r}: use 'eye_in_hand' or 'eye_to_hand'")
    return solve_ax_xb(A, B)


# ------------------------------------------------------------------------------------ the command
def _transform(d, where: str) -> np.ndarray:
    if isinstance(d, dict) and "translation" in d:
        return pose_matrix(d["translation"], d.get("rotation_xyzw", [0.0, 0.0, 0.0, 1.0]))
    M = np.asarray(d, dtype=float)
    if M.shape != (4, 4):
        raise ValueError(f"{where}: need {{translation, rotation_xyzw}} or a 4x4 matrix")
    return M


def load_stations(path: str | Path) -> tuple[list[np.ndarray], list[np.ndarray]]:
    """A stations YAML -> (base_T_hand list, camera_T_target list). Format::

        stations:
          - joints: [q1, ..., q7]            # rad, measured at rest; or base_T_hand: {translation, rotation_xyzw}
            camera_T_target: {translation: [x, y, z], rotation_xyzw: [x, y, z, w]}   # or a 4x4 list
    """
    data = yaml.safe_load(Path(path).read_text())
    if not isinstance(data, dict) or not isinstance(data.get("stations"), list):
        raise ValueError(f"{path}: needs a list `stations`")
    ik = None
    H, C = [], []
    for i, s in enumerate(data["stations"]):
        where = f"{path}: station {i}"
        if "joints" in s:
            if ik is None:
                from rvt_ros.control.ik import PandaIK  # lazy: pinocchio only for stations given as joint angles

                ik = PandaIK()
            q = np.asarray(s["joints"], dtype=float)
            if q.shape != (7,):
                raise ValueError(f"{where}: joints needs 7 values")
            H.append(ik.link_poses(q)[HAND_FRAME])
        elif "base_T_hand" in s:
            H.append(_transform(s["base_T_hand"], where))
        else:
            raise ValueError(f"{where}: needs joints or base_T_hand")
        if "camera_T_target" not in s:
            raise ValueError(f"{where}: needs camera_T_target")
        C.append(_transform(s["camera_T_target"], where))
    return H, C


def main(argv=None) -> int:
    """`python -m rvt_ros.perception.calibration STATIONS.yaml --camera NAME --mode eye_in_hand|eye_to_hand
    [--out calib.yaml]`: solve the hand-eye problem and add the camera to the calibration file."""
    parser = argparse.ArgumentParser(prog="rvt_ros.perception.calibration", description=main.__doc__)
    parser.add_argument("stations", help="stations YAML (see load_stations)")
    parser.add_argument("--camera", required=True, help="camera name, e.g. wrist or front")
    parser.add_argument("--mode", required=True, choices=("eye_in_hand", "eye_to_hand"),
                        help="eye_in_hand: camera on the hand, target fixed; eye_to_hand: camera fixed, target on the hand")
    parser.add_argument("--out", default="calibration.yaml", help="calibration file to create or update")
    args = parser.parse_args(argv)
    try:
        H, C = load_stations(args.stations)
        X = solve_hand_eye(H, C, args.mode)
    except ValueError as e:
        print(f"calibration: FAILED: {e}")
        return 1
    # residual: how well one fixed target pose explains every station
    if args.mode == "eye_in_hand":
        targets = [h @ X @ c for h, c in zip(H, C)]  # base <- target, constant
    else:
        targets = [invert(h) @ X @ c for h, c in zip(H, C)]  # hand <- target, constant
    mean = targets[0]
    res = [transform_distance(mean, t) for t in targets[1:]]
    cams = load_calibration(args.out) if Path(args.out).is_file() else {}
    cams[args.camera] = CameraExtrinsic(args.camera, HAND_FRAME if args.mode == "eye_in_hand" else BASE_FRAME, X)
    save_calibration(args.out, cams)
    t, q = matrix_pose(X)
    print(f"calibration: {args.camera} ({args.mode}, {len(H)} stations): translation {np.round(t, 4).tolist()} m, "
          f"rotation_xyzw {np.round(q, 5).tolist()}")
    print(f"calibration: target consistency over stations: max {max(r[0] for r in res) * 1e3:.1f} mm, "
          f"{max(r[1] for r in res):.2f} deg; wrote {args.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
