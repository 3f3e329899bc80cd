"""Multi-camera fusion: assemble frame sets by stamp, then back-project, merge and crop to the workspace.

Two pieces, both free of ROS:
- `FrameSetAssembler` buffers each camera's colour, depth, intrinsics and pose as they arrive and
  hands out *frame sets*: one colour + depth pair per camera whose stamps all lie within `slop_s`
  of each other. Sets are never mixed from frames further apart than that. Cameras that stop
  sending are reported (`health()`), and a partial set (the live cameras only) is produced only
  when `allow_partial` is on, marked as such.
- `fuse(frames, workspace)` back-projects each frame (`depth_to_points`: plain pinhole, pose base <-
  optical), merges them, drops NaN / no-return pixels and everything outside the workspace cube,
  and optionally voxel-down-samples with open3d.

Times are seconds on one clock (ROS time: sim time under use_sim_time). Stamps are the sensors'
header stamps; "now" is the receiving node's clock, used only for staleness.
"""
from __future__ import annotations

from collections import deque
from dataclasses import dataclass, field

import numpy as np

from rvt_ros.core.workspace import Workspace
from rvt_ros.perception.depth import depth_in_metres, depth_to_points


@dataclass
class CameraFrame:
    """One camera's synchronized images with their calibration.

    rgb (H, W, 3) uint8; depth (H, W) float32 metres (NaN/0 = no return) or uint16 millimetres
    (0 = no return); K (3, 3) intrinsics with (0, 0) at the first pixel's centre; pose (4, 4)
    base (panda_link0) <- optical frame; stamp: seconds (the depth image's stamp)."""

    name: str
    stamp: float
    rgb: np.ndarray
    depth: np.ndarray
    K: np.ndarray
    pose: np.ndarray


@dataclass
class FrameSet:
    """Frames of several cameras taken together. stamp = the OLDEST member's stamp, so "a set
    stamped after t" means every image in it was taken after t. spread_s = newest - oldest stamp."""

    stamp: float
    frames: list[CameraFrame]
    missing: list[str] = field(default_factory=list)  # cameras left out (partial sets only)
    spread_s: float = 0.0

    @property
    def partial(self) -> bool:
        return bool(self.missing)

    @property
    def cameras(self) -> list[str]:
        return [f.name for f in self.frames]


@dataclass
class Cloud:
    """A fused point cloud: points (N, 3) float32 metres in the base frame, colors (N, 3) float32
    in [0, 1], per_camera: how many points each camera contributed (after cropping, before voxels)."""

    points: np.ndarray
    colors: np.ndarray
    per_camera: dict[str, int]

    def __len__(self) -> int:
        return len(self.points)


def frame_points(frame: CameraFrame, workspace: Workspace) -> tuple[np.ndarray, np.ndarray]:
    """One frame -> (points (n, 3) float32 m, colors (n, 3) float32 [0, 1]) inside the workspace.

    Raises ValueError when the images or calibration do not fit together."""
    depth = np.asarray(frame.depth)
    rgb = np.asarray(frame.rgb)
    if depth.ndim != 2:
        raise ValueError(f"{frame.name}: depth must be (H, W), got {depth.shape}")
    if rgb.shape != depth.shape + (3,):
        raise ValueError(f"{frame.name}: colour {rgb.shape} and depth {depth.shape} images do not match (need a registered depth)")
    K, pose = np.asarray(frame.K, dtype=np.float64), np.asarray(frame.pose, dtype=np.float64)
    if K.shape != (3, 3) or not (K[0, 0] > 0 and K[1, 1] > 0):
        raise ValueError(f"{frame.name}: bad intrinsics K {K.tolist()}")
    if pose.shape != (4, 4) or not np.all(np.isfinite(pose)):
        raise ValueError(f"{frame.name}: bad pose {pose.tolist()}")
    points = depth_to_points(depth, K, pose).reshape(-1, 3)
    lo, hi = workspace.lower, workspace.upper
    keep = np.ones(len(points), dtype=bool)
    for axis in range(3):  # per column: ~3x faster than np.all over an (N, 3) mask
        column = points[:, axis]
        keep &= column >= np.float32(lo[axis])
        keep &= column <= np.float32(hi[axis])  # NaN (no return) fails both comparisons
    index = np.flatnonzero(keep)
    colors = rgb.reshape(-1, 3).take(index, axis=0).astype(np.float32)
    colors *= np.float32(1 / 255)
    return points.take(index, axis=0), colors


def fuse(frames: list[CameraFrame], workspace: Workspace, voxel_size_m: float = 0.0) -> Cloud:
    """Back-project every frame, merge, crop to the workspace and drop no-return pixels.

    voxel_size_m > 0: down-sample with open3d's voxel grid (one point per occupied voxel, the mean
    of its points and colours). Worth it only for dense multi-camera clouds; rendering does not need it.
    """
    points, colors, counts = [], [], {}
    for frame in frames:
        p, c = frame_points(frame, workspace)
        points.append(p)
        colors.append(c)
        counts[frame.name] = len(p)
    if not points:
        return Cloud(np.zeros((0, 3), np.float32), np.zeros((0, 3), np.float32), counts)
    p, c = np.concatenate(points), np.concatenate(colors)
    if voxel_size_m and voxel_size_m > 0 and len(p):
        p, c = voxel_down_sample(p, c, voxel_size_m)
    return Cloud(p, c, counts)


def voxel_down_sample(points: np.ndarray, colors: np.ndarray, voxel_size_m: float) -> tuple[np.ndarray, np.ndarray]:
    """open3d voxel grid filter: (N, 3) m, (N, 3) [0, 1] -> one averaged point per occupied voxel."""
    import open3d as o3d  # lazy: open3d takes ~1 s to import and most callers never down-sample

    cloud = o3d.geometry.PointCloud()
    cloud.points = o3d.utility.Vector3dVector(points.astype(np.float64))
    cloud.colors = o3d.utility.Vector3dVector(colors.astype(np.float64))
    down = cloud.voxel_down_sample(float(voxel_size_m))
    return np.asarray(down.points, dtype=np.float32), np.asarray(down.colors, dtype=np.float32)


# ------------------------------------------------------------------------------------ frame sets
#: Camera states in health(): images arriving and calibrated / no image for stale_after_s / never
#: any image / images but no camera_info / images but no pose.
CAMERA_OK, CAMERA_STALE, CAMERA_MISSING, CAMERA_NO_INFO, CAMERA_NO_POSE = "ok", "stale", "missing", "no_info", "no_pose"


@dataclass
class _Camera:
    color: deque
    depth: deque
    poses: deque
    K: np.ndarray | None = None
    last_rx: float | None = None  # receive time (now) of the newest image
    last_stamp: float | None = None  # stamp of the newest image
    moving: bool = False  # the pose has changed at least once (e.g. the wrist camera)
    matched_pose_stamps: set = field(default_factory=set)  # pose stamps seen to equal an image stamp
    per_frame: bool = False  # poses come with every frame (stamp = image stamp), as camera_node sends them


class FrameSetAssembler:
    """Buffers per-camera streams and emits synchronized frame sets.

    cameras: names; slop_s: the most two images of one set may be apart (the sim's are identical,
    real cameras' are not); stale_after_s: a camera whose newest image arrived longer ago than this
    (by `now`) is stale, and a set older than this is dropped; allow_partial: emit sets of the live
    cameras when some are stale or missing (flagged `FrameSet.missing`), instead of waiting.

    Poses: an image uses the pose stamped within slop_s of it. A camera whose pose has never changed
    and that does not send a pose with every frame (a fixed camera with one latched pose) uses its
    newest pose for any image. A camera whose pose changed at least once (it rides on the arm), or
    whose poses carry its frames' stamps, waits for the pose of the image's stamp.
    """

    def __init__(self, cameras, slop_s: float = 0.01, stale_after_s: float = 1.0, allow_partial: bool = False, buffer_size: int = 8, start_s: float | None = None):
        cameras = list(cameras)
        if not cameras:
            raise ValueError("FrameSetAssembler needs at least one camera")
        if len(set(cameras)) != len(cameras):
            raise ValueError(f"duplicate camera names in {cameras}")
        self.names = cameras
        self.slop_s = float(slop_s)
        self.stale_after_s = float(stale_after_s)
        self.allow_partial = bool(allow_partial)
        self._cams = {n: _Camera(deque(maxlen=buffer_size), deque(maxlen=buffer_size), deque(maxlen=buffer_size)) for n in cameras}
        self._start = start_s
        self.last_set_stamp: float | None = None
        self.emitted = 0
        self.dropped_stale = 0

    def _cam(self, name: str) -> _Camera:
        try:
            return self._cams[name]
        except KeyError:
            raise KeyError(f"unknown camera {name!r}; configured: {self.names}") from None

    def _seen(self, now: float | None, cam: _Camera, stamp: float) -> None:
        if self._start is None and now is not None:
            self._start = now
        if now is not None:
            cam.last_rx = now if cam.last_rx is None else max(cam.last_rx, now)
        cam.last_stamp = stamp if cam.last_stamp is None else max(cam.last_stamp, stamp)

    # ---------------------------------------------------------------- input
    def add_color(self, name: str, stamp: float, rgb: np.ndarray, now: float | None = None) -> None:
        cam = self._cam(name)
        cam.color.append((float(stamp), rgb))
        self._seen(now, cam, float(stamp))

    def add_depth(self, name: str, stamp: float, depth: np.ndarray, now: float | None = None) -> None:
        cam = self._cam(name)
        cam.depth.append((float(stamp), depth))
        self._seen(now, cam, float(stamp))
        for t, _ in cam.poses:
            if abs(t - float(stamp)) <= self.slop_s:
                self._pose_matched(cam, t)

    def set_intrinsics(self, name: str, K: np.ndarray) -> None:
        self._cam(name).K = np.asarray(K, dtype=np.float64).reshape(3, 3)

    def add_pose(self, name: str, stamp: float, pose: np.ndarray) -> None:
        cam = self._cam(name)
        pose = np.asarray(pose, dtype=np.float64).reshape(4, 4)
        if cam.poses and not np.allclose(cam.poses[-1][1], pose, atol=1e-9):
            cam.moving = True
        cam.poses.append((float(stamp), pose))
        if any(abs(t - stamp) <= self.slop_s for q in (cam.color, cam.depth) for t, _ in q):
            self._pose_matched(cam, float(stamp))

    def _pose_matched(self, cam: _Camera, stamp: float) -> None:
        if not cam.per_frame:
            cam.matched_pose_stamps.add(stamp)
            cam.per_frame = len(cam.matched_pose_stamps) >= 2

    def note_time(self, now: float) -> None:
        """Start the staleness clock (a camera that never sends becomes 'missing' after stale_after_s)."""
        if self._start is None:
            self._start = now

    # ---------------------------------------------------------------- state
    def camera_state(self, name: str, now: float | None = None) -> str:
        cam = self._cam(name)
        if cam.last_rx is None and cam.last_stamp is None:
            return CAMERA_MISSING
        if now is not None and cam.last_rx is not None and now - cam.last_rx > self.stale_after_s:
            return CAMERA_STALE
        if cam.K is None:
            return CAMERA_NO_INFO
        if not cam.poses:
            return CAMERA_NO_POSE
        return CAMERA_OK

    def health(self, now: float | None = None) -> dict:
        """{"state": "ok" | "waiting" | "partial", "message": str, "cameras": {name: {"state", "last_stamp", "age_s"}}}.

        "waiting": a complete set cannot be made (some camera not ok); with allow_partial it is
        "partial" instead, as long as at least one camera is ok. Cameras that never sent anything
        count as "waiting" only until stale_after_s after the first call that knew the time."""
        cams = {}
        for name in self.names:
            cam = self._cams[name]
            age = None if (now is None or cam.last_rx is None) else round(now - cam.last_rx, 6)
            cams[name] = {"state": self.camera_state(name, now), "last_stamp": cam.last_stamp, "age_s": age}
        bad = {n: c["state"] for n, c in cams.items() if c["state"] != CAMERA_OK}
        if not bad:
            return {"state": "ok", "message": f"{len(self.names)} camera(s) ok", "cameras": cams}
        detail = ", ".join(f"{n}: {s}" for n, s in bad.items())
        if self.allow_partial and len(bad) < len(self.names):
            return {"state": "partial", "message": f"fusing without {detail}", "cameras": cams}
        return {"state": "waiting", "message": f"no complete frame set: {detail}", "cameras": cams}

    # ---------------------------------------------------------------- output
    def _pairs(self, cam: _Camera) -> list[tuple[float, np.ndarray, np.ndarray, np.ndarray]]:
        """(stamp, rgb, depth, pose) for each depth image with a colour image and a pose within slop."""
        out = []
        for t_depth, depth in cam.depth:
            color = min(cam.color, key=lambda e: abs(e[0] - t_depth), default=None)
            if color is None or abs(color[0] - t_depth) > self.slop_s:
                continue
            pose = min(cam.poses, key=lambda e: abs(e[0] - t_depth), default=None)
            if pose is None:
                continue
            if abs(pose[0] - t_depth) > self.slop_s:
                if cam.moving or cam.per_frame:
                    continue  # wait for the pose of this image's stamp
                pose = cam.poses[-1]
            out.append((min(t_depth, color[0]), color[1], depth, pose[1]))
        return out

    def pop(self, now: float | None = None) -> FrameSet | None:
        """The newest new frame set, or None. Buffered images up to that set's stamps are consumed.
        A set older than stale_after_s (by `now`) is dropped and counted in `dropped_stale`."""
        states = {n: self.camera_state(n, now) for n in self.names}
        live = [n for n, s in states.items() if s == CAMERA_OK]
        if len(live) < len(self.names):
            if not (self.allow_partial and live):
                return None
            # Right after start, a camera that has not sent everything yet is slow, not gone: wait.
            starting = now is None or self._start is None or now - self._start <= self.stale_after_s
            if starting and any(s != CAMERA_STALE for s in states.values() if s != CAMERA_OK):
                return None
        pairs = {n: self._pairs(self._cams[n]) for n in live}
        if any(not p for p in pairs.values()):
            return None
        newer = lambda t: self.last_set_stamp is None or t > self.last_set_stamp  # noqa: E731
        candidates = sorted({p[0] for ps in pairs.values() for p in ps if newer(p[0])}, reverse=True)
        for t_ref in candidates:
            chosen = {}
            for n in live:
                inside = [p for p in pairs[n] if t_ref <= p[0] <= t_ref + self.slop_s]
                if not inside:
                    break
                chosen[n] = min(inside, key=lambda p: p[0])
            else:
                stamps = [p[0] for p in chosen.values()]
                self._consume(max(stamps))
                self.last_set_stamp = min(stamps)
                if now is not None and now - self.last_set_stamp > self.stale_after_s:
                    self.dropped_stale += 1
                    return None
                frames = [CameraFrame(n, p[0], p[1], p[2], self._cams[n].K, p[3]) for n, p in chosen.items()]
                self.emitted += 1
                return FrameSet(min(stamps), frames, [n for n in self.names if n not in chosen], max(stamps) - min(stamps))
        return None

    def _consume(self, up_to: float) -> None:
        for cam in self._cams.values():
            for q in (cam.color, cam.depth):
                while q and q[0][0] <= up_to:
                    q.popleft()
            # keep at least the newest pose: a fixed camera's latched pose is sent once
            while len(cam.poses) > 1 and cam.poses[1][0] <= up_to:
                cam.poses.popleft()


def depth_is_empty(depth: np.ndarray) -> bool:
    """True when a depth image has no return at all (all NaN / 0)."""
    return not np.any(np.isfinite(depth_in_metres(np.asarray(depth))))
