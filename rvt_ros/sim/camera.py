"""Simulated RGB-D cameras: specs, poses, intrinsics (the rig every simulated world uses) and
TinyRenderer rendering in any pybullet client.

The same code renders inside camera_node's mirror world and straight from the physics world in
the in-process tools:

    from rvt_ros.sim.camera import camera_specs, render_frames
    specs = camera_specs(["front", "wrist"], width=128, height=128)
    frames = render_frames(scene, specs, stamp_s=world.time_s)   # scene: rvt_ros.sim.world.Scene
    frames["front"].rgb (H, W, 3) uint8; .depth (H, W) float32 m, NaN = no return;
    frames["front"].K (3, 3); .pose (4, 4) base <- optical frame

Conventions: the optical frame has z forward, x right, y down. K puts pixel (col, row) = (0, 0)
at the centre of the first pixel *as TinyRenderer samples it*: TinyRenderer takes pixel (c, r)
at NDC (2c/W - 1, 1 - 2(r+1)/H), so cx = W/2 and cy = H/2 - 1 (not W/2 - 0.5, H/2 - 0.5).
With that K, plain pinhole back-projection (rvt_ros.perception.depth_to_points) is exact.
"""
from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from rvt_ros.core import franka

CAMERA_NAMES = ("front", "left_shoulder", "right_shoulder", "wrist")


def look_at(eye, target, up=(0.0, 0.0, 1.0)) -> np.ndarray:
    """(4, 4) parent <- optical frame of a camera at `eye` looking at `target` (parent coordinates, m);
    `up` points towards the top of the image."""
    eye, target, up = (np.asarray(v, dtype=float) for v in (eye, target, up))
    z = target - eye
    z /= np.linalg.norm(z)
    x = np.cross(z, up)
    if np.linalg.norm(x) < 1e-9:
        raise ValueError("camera up vector is parallel to its viewing direction")
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    T = np.eye(4)
    T[:3, 0], T[:3, 1], T[:3, 2], T[:3, 3] = x, y, z, eye
    return T


@dataclass(frozen=True)
class CameraSpec:
    """One camera. Either fixed in the base frame (`fixed_pose`: base <- optical) or riding on a
    Panda link (`link` with `mount`: link <- optical). fov_deg is the vertical field of view;
    near_m/far_m bound the depth range (no return beyond far_m)."""

    name: str
    width: int = 128
    height: int = 128
    fov_deg: float = 60.0
    near_m: float = 0.01
    far_m: float = 4.0
    fixed_pose: tuple | None = None  # (4, 4) as nested tuples, base <- optical
    link: str | None = None
    mount: tuple | None = None  # (4, 4) as nested tuples, link <- optical

    @property
    def optical_frame(self) -> str:
        return f"{self.name}_optical_frame"

    def intrinsics(self) -> np.ndarray:
        """(3, 3) K with TinyRenderer's pixel offset (see the module docstring)."""
        f_ndc = 1.0 / np.tan(np.radians(self.fov_deg) / 2)
        fy = self.height / 2 * f_ndc
        fx = fy  # square pixels: pybullet's aspect = W/H scales NDC x so that fx == fy
        return np.array([[fx, 0.0, self.width / 2], [0.0, fy, self.height / 2 - 1.0], [0.0, 0.0, 1.0]])

    def pose(self, panda=None) -> np.ndarray:
        """(4, 4) base <- optical frame now; `panda` (rvt_ros.sim.panda.Panda) for link-mounted cameras."""
        if self.link is None:
            return np.array(self.fixed_pose, dtype=float)
        if panda is None:
            raise ValueError(f"camera {self.name} rides on {self.link}: it needs the Panda")
        return panda.link_pose(self.link) @ np.array(self.mount, dtype=float)

    def mount_matrix(self) -> np.ndarray:
        """(4, 4) link <- optical for a link-mounted camera."""
        return np.array(self.mount, dtype=float)


def _nested(T: np.ndarray) -> tuple:
    return tuple(tuple(float(v) for v in row) for row in T)


#: The default rig (128x128 as in the paper): a front camera across the table, two over the
#: robot's shoulders, and one on the hand looking past the fingertips.
DEFAULT_CAMERAS: dict[str, CameraSpec] = {
    # Placed so that about half of each image falls inside Workspace.sim_table() and together
    # they see 98% of its table area (the rest is under props): `rvt-ros bench sim`.
    "front": CameraSpec("front", fov_deg=45.0, fixed_pose=_nested(look_at((1.25, 0.0, 0.75), (0.55, 0.0, 0.15)))),
    "left_shoulder": CameraSpec(
        "left_shoulder", fov_deg=45.0, fixed_pose=_nested(look_at((0.1, 0.5, 0.8), (0.55, 0.0, 0.15)))
    ),
    "right_shoulder": CameraSpec(
        "right_shoulder", fov_deg=45.0, fixed_pose=_nested(look_at((0.1, -0.5, 0.8), (0.55, 0.0, 0.15)))
    ),
    # In panda_hand: z points to the fingertips (panda_grasptarget at z = 0.105), the fingers open
    # along y. The camera sits beside the hand body (+x) and looks past the fingertips.
    "wrist": CameraSpec(
        "wrist", fov_deg=70.0, link=franka.HAND_FRAME,
        mount=_nested(look_at((0.06, 0.0, 0.02), (0.0, 0.0, 0.25), up=(1.0, 0.0, 0.0))),
    ),
}


def camera_specs(names=CAMERA_NAMES, width: int = 128, height: int = 128) -> list[CameraSpec]:
    """Default specs for `names` (any subset of CAMERA_NAMES) at width x height pixels."""
    unknown = [n for n in names if n not in DEFAULT_CAMERAS]
    if unknown:
        raise ValueError(f"unknown cameras {unknown}; known: {list(DEFAULT_CAMERAS)}")
    if not names:
        raise ValueError("no cameras")
    return [replace(DEFAULT_CAMERAS[n], width=int(width), height=int(height)) for n in names]


@dataclass
class Frame:
    """One camera's image at one stamp: rgb (H, W, 3) uint8, depth (H, W) float32 m (NaN = no return),
    K (3, 3), pose (4, 4) base <- optical, stamp_s sim seconds."""

    name: str
    rgb: np.ndarray
    depth: np.ndarray
    K: np.ndarray
    pose: np.ndarray
    stamp_s: float


def render(client: int, spec: CameraSpec, pose: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Render spec from `pose` (4, 4 base <- optical) in pybullet `client` with TinyRenderer.
    Returns rgb (H, W, 3) uint8 and depth (H, W) float32 metres along the optical axis, NaN = none."""
    import pybullet as pb  # lazy: the rig above serves worlds without pybullet (rvt_ros.sim.maniskill)

    gl = pose @ np.diag([1.0, -1.0, -1.0, 1.0])  # OpenGL camera: y up, looking along -z
    view = np.linalg.inv(gl).T.reshape(-1).tolist()  # column-major
    proj = pb.computeProjectionMatrixFOV(spec.fov_deg, spec.width / spec.height, spec.near_m, spec.far_m)
    _, _, rgba, zbuf, _ = pb.getCameraImage(
        spec.width, spec.height, viewMatrix=view, projectionMatrix=proj, renderer=pb.ER_TINY_RENDERER,
        flags=pb.ER_NO_SEGMENTATION_MASK, shadow=0, physicsClientId=client,
    )
    rgb = np.asarray(rgba, dtype=np.uint8).reshape(spec.height, spec.width, 4)[:, :, :3].copy()
    d = np.asarray(zbuf, dtype=np.float64).reshape(spec.height, spec.width)
    near, far = spec.near_m, spec.far_m
    depth = (far * near / (far - (far - near) * d)).astype(np.float32)
    depth[d >= 1.0 - 1e-7] = np.nan  # the far plane: nothing there
    return rgb, depth


def render_frames(scene, specs, stamp_s: float) -> dict[str, Frame]:
    """Render every spec in `scene` (rvt_ros.sim.world.Scene: its client and Panda) as it is now."""
    frames = {}
    for spec in specs:
        pose = spec.pose(scene.panda)
        rgb, depth = render(scene.client, spec, pose)
        frames[spec.name] = Frame(spec.name, rgb, depth, spec.intrinsics(), pose, float(stamp_s))
    return frames
