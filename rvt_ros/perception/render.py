"""RVT's virtual views: orthographic re-rendering of a point cloud from the 5 faces of the workspace cube.

Output of `OrthoRenderer.render`: (V, 7, S, S) float32, V = 5 views in `VIEWS` order
(top, front, back, left, right), channels r, g, b, depth, x, y, z:
- r, g, b: the winning point's colour in [0, 1];
- depth: metres from the view's near cube face (the face the view looks through) to the point,
  in [0, size]: e.g. the top view's depth is z_top_face - z (decoded from the z-buffer key, so
  quantized to size / 2**30 or finer: under a nanometre);
- x, y, z: the winning point's world (panda_link0) coordinates in metres (RVT's correspondence channels).

Pixel geometry follows `rvt_ros.core.workspace` exactly: integer (col, row) is a pixel centre,
pixel k along an axis covers [lo + k*d, lo + (k+1)*d) with d = size / S (mirrored for a flipped axis).
A point belongs to the pixel whose centre is nearest (`pixel_index`: floor(uv + 0.5)); the nearest
point (smallest depth) wins. With splat_radius_px = r > 0, holes are filled: a pixel no point hits
directly takes, from the pixels within r pixels (a disc), the winner at the smallest distance ring,
then the smallest depth. A pixel hit directly always keeps its own winner, so edges do not grow.
Pixels nobody reaches hold the BACKGROUND_* values.

The z-buffer is one `scatter_reduce(amin)` over packed int64 keys (ring | quantized depth | point id),
the hole fill a few shifted image minima, so there are no Python loops over points and the same
code runs on CPU and GPU.
"""
from __future__ import annotations

import math

import numpy as np
import torch

from rvt_ros.core.workspace import VIEW_NAMES, VIEWS, Workspace

#: Channel order of every rendered view.
CHANNELS = ("r", "g", "b", "depth", "x", "y", "z")
NUM_CHANNELS = len(CHANNELS)
#: Background (no point reaches the pixel): black, depth -1 (never a valid depth, which is >= 0), xyz 0.
#: Test for "empty" with `depth < 0`.
BACKGROUND_RGB = 0.0
BACKGROUND_DEPTH = -1.0
BACKGROUND_XYZ = 0.0
#: Meaning of the depth channel, written into the config so a changed definition is a config mismatch.
DEPTH_DEFINITION = "distance_from_near_face_m"
CONFIG_TYPE = "OrthoRenderer"
CONFIG_VERSION = 1

_INT64_MAX = torch.iinfo(torch.int64).max


def _background_vector() -> list[float]:
    return [BACKGROUND_RGB] * 3 + [BACKGROUND_DEPTH] + [BACKGROUND_XYZ] * 3


def _splat_offsets(radius_px: int) -> list[tuple[int, int, int]]:
    """(d_col, d_row, ring) for every offset of the disc of radius_px, ring = rank of its distance
    (0 = the point's own pixel), sorted by ring."""
    offsets = [(dc, dr) for dr in range(-radius_px, radius_px + 1) for dc in range(-radius_px, radius_px + 1) if dc * dc + dr * dr <= radius_px * radius_px]
    distances = sorted({dc * dc + dr * dr for dc, dr in offsets})
    rank = {d: i for i, d in enumerate(distances)}
    return sorted(((dc, dr, rank[dc * dc + dr * dr]) for dc, dr in offsets), key=lambda o: o[2])


class OrthoRenderer:
    """Renders a point cloud from the 5 orthographic views around a workspace cube.

    workspace: the cube (metres, panda_link0); image_size: S, pixels per side; splat_radius_px:
    hole-filling radius in pixels (0 = one pixel per point). Points outside the cube are dropped.
    """

    def __init__(self, workspace: Workspace, image_size: int = 220, splat_radius_px: int = 0):
        if int(image_size) != image_size or image_size < 1:
            raise ValueError(f"image_size must be a positive integer, got {image_size!r}")
        if int(splat_radius_px) != splat_radius_px or not 0 <= splat_radius_px <= 8:
            raise ValueError(f"splat_radius_px must be an integer in 0..8, got {splat_radius_px!r}")
        self.workspace = workspace
        self.image_size = int(image_size)
        self.splat_radius_px = int(splat_radius_px)
        self.views = VIEWS
        self.num_views = len(VIEWS)
        self._offsets = _splat_offsets(self.splat_radius_px)
        # Affine map world -> (col, row, depth) per view: uvd = p @ A[v].T + b[v].
        S, s = self.image_size, workspace.size
        d = s / S
        A = np.zeros((self.num_views, 3, 3))
        b = np.zeros((self.num_views, 3))
        c = np.asarray(workspace.center, dtype=float)
        for v, view in enumerate(VIEWS):
            for k, (axis, sign) in enumerate(((view.col_axis, view.col_sign), (view.row_axis, view.row_sign))):
                # continuous pixel coordinate: sign * (w - c) / d + S/2 - 1/2 (integer = pixel centre)
                A[v, k, axis] = sign / d
                b[v, k] = S / 2 - 0.5 - sign * c[axis] / d
            A[v, 2, view.depth_axis] = view.depth_sign  # depth = sign * (w - c) + s/2 (near face at 0)
            b[v, 2] = s / 2 - view.depth_sign * c[view.depth_axis]
        self._A = torch.from_numpy(A)
        self._b = torch.from_numpy(b)
        self._cache: dict = {}

    # ---------------------------------------------------------------- configuration
    @property
    def pixel_size_m(self) -> float:
        """Edge of one pixel in metres (size / S)."""
        return self.workspace.size / self.image_size

    def to_config(self) -> dict:
        """JSON-able dict of everything that changes the views; `from_config` rebuilds the renderer.

        {"type": "OrthoRenderer", "version": 1, "workspace": {"center": [x, y, z], "size": s},
         "image_size": S, "splat_radius_px": r, "views": [...], "channels": [...],
         "depth": "distance_from_near_face_m", "background": {"rgb": 0.0, "depth": -1.0, "xyz": 0.0}}
        """
        return {
            "type": CONFIG_TYPE,
            "version": CONFIG_VERSION,
            "workspace": self.workspace.to_dict(),
            "image_size": self.image_size,
            "splat_radius_px": self.splat_radius_px,
            "views": list(VIEW_NAMES),
            "channels": list(CHANNELS),
            "depth": DEPTH_DEFINITION,
            "background": {"rgb": BACKGROUND_RGB, "depth": BACKGROUND_DEPTH, "xyz": BACKGROUND_XYZ},
        }

    @classmethod
    def from_config(cls, config: dict) -> "OrthoRenderer":
        """Inverse of to_config. Raises ValueError when the dict is malformed or describes views this
        code does not render (other view set, channels, depth definition or background)."""
        if not isinstance(config, dict):
            raise ValueError(f"renderer config must be a dict, got {type(config).__name__}")
        if config.get("type", CONFIG_TYPE) != CONFIG_TYPE:
            raise ValueError(f"renderer config type {config.get('type')!r} is not {CONFIG_TYPE!r}")
        try:
            workspace = Workspace.from_dict(config["workspace"])
            if len(workspace.center) != 3:
                raise ValueError(f"workspace center must have 3 coordinates, got {list(workspace.center)}")
            renderer = cls(workspace, image_size=config["image_size"], splat_radius_px=config.get("splat_radius_px", 0))
        except (KeyError, TypeError, ValueError) as e:
            raise ValueError(f"invalid renderer config: {type(e).__name__}: {e}") from None
        differences = config_differences(renderer.to_config(), {**renderer.to_config(), **config})
        if differences:
            raise ValueError("renderer config describes views this renderer does not make: " + "; ".join(differences))
        return renderer

    def __repr__(self) -> str:
        ws = self.workspace
        return f"OrthoRenderer(Workspace(center={ws.center}, size={ws.size}), image_size={self.image_size}, splat_radius_px={self.splat_radius_px})"

    # ---------------------------------------------------------------- geometry
    def _affine(self, device, dtype):
        key = (str(device), dtype)
        if key not in self._cache:
            self._cache[key] = (self._A.to(device=device, dtype=dtype), self._b.to(device=device, dtype=dtype))
        return self._cache[key]

    def _axis_map(self, device):
        """(axes (V*3,) int64, scale (V*3,), offset (V*3,)): uvd[:, 3v + k] = p[:, axes] * scale + offset."""
        key = ("axis", str(device))
        if key not in self._cache:
            A, b = self._A, self._b
            axes = A.abs().argmax(dim=2).reshape(-1)
            scale = A.reshape(-1, 3).gather(1, axes[:, None]).squeeze(1)
            self._cache[key] = (axes.to(device), scale.to(device, torch.float32), b.reshape(-1).to(device, torch.float32))
        return self._cache[key]

    def project(self, points) -> tuple[torch.Tensor, torch.Tensor]:
        """Float pixel coordinates and depth of points in every view (no cropping).

        points: (..., N, 3) metres (tensor or array). Returns uv (..., V, N, 2) float (col, row), integer =
        pixel centre, and depth (..., V, N) metres from each view's near face. A point inside the cube
        lands in pixel round(uv) of `render`, with the same depth.
        """
        p = torch.as_tensor(points)
        if not p.is_floating_point():
            p = p.float()
        A, b = self._affine(p.device, p.dtype)
        uvd = torch.einsum("...nk,vjk->...vnj", p, A) + b[:, None, :]
        return uvd[..., :2], uvd[..., 2]

    def unproject(self, uv, depth) -> torch.Tensor:
        """Inverse of project: uv (..., V, N, 2) and depth (..., V, N) -> world points (..., V, N, 3)."""
        uv = torch.as_tensor(uv)
        uvd = torch.cat([uv, torch.as_tensor(depth, dtype=uv.dtype, device=uv.device)[..., None]], dim=-1)
        A, b = self._affine(uv.device, uv.dtype)
        return torch.einsum("...vnj,vkj->...vnk", uvd - b[:, None, :], torch.linalg.inv(A))

    # ---------------------------------------------------------------- rendering
    def render(self, points, colors) -> torch.Tensor:
        """points (N, 3) metres, colors (N, 3) in [0, 1] -> (V, 7, S, S) float32 on points' device."""
        p = torch.as_tensor(points, dtype=torch.float32)
        c = torch.as_tensor(colors, dtype=torch.float32, device=p.device)
        _check_cloud(p, c)
        return self._render_flat(p, c, None, 1)[0]

    def render_batch(self, points, colors=None, mask=None) -> torch.Tensor:
        """Batched render for training -> (B, V, 7, S, S).

        Either lists of B clouds (points[i] (N_i, 3), colors[i] (N_i, 3)), or a padded batch
        points (B, N, 3), colors (B, N, 3) with an optional mask (B, N) bool of real points.
        """
        if isinstance(points, (list, tuple)):
            if colors is None or len(colors) != len(points):
                raise ValueError("render_batch: give one colors array per cloud")
            if len(points) == 0:
                raise ValueError("render_batch: empty list of clouds")
            ps = [torch.as_tensor(p, dtype=torch.float32) for p in points]
            device = ps[0].device
            cs = [torch.as_tensor(c, dtype=torch.float32, device=device) for c in colors]
            for p, c in zip(ps, cs):
                _check_cloud(p, c)
            sizes = torch.tensor([len(p) for p in ps], device=device)
            batch = torch.repeat_interleave(torch.arange(len(ps), device=device), sizes)
            return self._render_flat(torch.cat([p.to(device) for p in ps]), torch.cat(cs), batch, len(ps))
        p = torch.as_tensor(points, dtype=torch.float32)
        if p.ndim != 3 or p.shape[-1] != 3:
            raise ValueError(f"render_batch: padded points must be (B, N, 3), got {tuple(p.shape)}")
        c = torch.as_tensor(colors, dtype=torch.float32, device=p.device)
        if c.shape != p.shape:
            raise ValueError(f"render_batch: colors {tuple(c.shape)} must match points {tuple(p.shape)}")
        B, N = p.shape[:2]
        batch = torch.arange(B, device=p.device).repeat_interleave(N)
        flat_p, flat_c = p.reshape(-1, 3), c.reshape(-1, 3)
        if mask is not None:
            keep = torch.as_tensor(mask, dtype=torch.bool, device=p.device).reshape(-1)
            flat_p, flat_c, batch = flat_p[keep], flat_c[keep], batch[keep]
        return self._render_flat(flat_p, flat_c, batch, B)

    def _fill_holes(self, zbuf: torch.Tensor, ring_shift: int) -> torch.Tensor:
        """Splat in image space: an empty pixel takes the best (ring, depth) key of its neighbours within
        the splat disc. Same result as splatting every point into the disc with ring-ranked keys (a
        neighbour's nearest point is its direct winner), at the cost of a few shifted image minima."""
        R = self.splat_radius_px
        S = self.image_size
        # (F.pad would pass the fill value through a float and wrap int64 max to min)
        padded = torch.full((zbuf.shape[0], S + 2 * R, S + 2 * R), _INT64_MAX, dtype=torch.int64, device=zbuf.device)
        padded[:, R : R + S, R : R + S] = zbuf
        best = torch.full_like(zbuf, _INT64_MAX)
        candidate = torch.empty_like(zbuf)
        for d_col, d_row, ring in self._offsets[1:]:  # a loop over the few disc offsets, never over points
            # the pixel (r, c) looks at its neighbour (r - d_row, c - d_col): that neighbour splats onto it
            shifted = padded[:, R - d_row : R - d_row + S, R - d_col : R - d_col + S]
            torch.bitwise_or(shifted, ring << ring_shift, out=candidate)  # MAX | ring stays MAX
            torch.minimum(best, candidate, out=best)
        return torch.where(zbuf == _INT64_MAX, best, zbuf)

    def _render_flat(self, points: torch.Tensor, colors: torch.Tensor, batch: torch.Tensor | None, B: int) -> torch.Tensor:
        """points (M, 3), colors (M, 3), batch (M,) sample index or None (all sample 0) -> (B, V, 7, S, S)."""
        S, V, size = self.image_size, self.num_views, self.workspace.size
        device = points.device
        n_pixels = B * V * S * S

        lo = torch.as_tensor(self.workspace.lower, dtype=torch.float32, device=device)
        hi = torch.as_tensor(self.workspace.upper, dtype=torch.float32, device=device)
        inside = ((points >= lo) & (points <= hi)).all(dim=1)  # NaN compares False: dropped too
        if not bool(inside.all()):
            points, colors = points[inside], colors[inside]
            batch = batch[inside] if batch is not None else None
        M = points.shape[0]

        # Packed key, smallest wins: ring (splat distance rank) | depth quantized | point id.
        # The view is implied by the pixel, so the id needs only log2(M) bits.
        id_bits = max(1, int(M).bit_length())  # M itself is the "no point" id
        ring_bits = max(1, int(self._offsets[-1][2]).bit_length())
        depth_bits = min(30, 62 - id_bits - ring_bits)
        if depth_bits < 16:
            raise ValueError(f"too many points to render at once ({M})")
        depth_scale = ((1 << depth_bits) - 1) / size

        zbuf = torch.full((n_pixels,), _INT64_MAX, dtype=torch.int64, device=device)
        if M > 0:
            # Each view's (col, row, depth) is one world axis times a scale plus an offset: a column
            # gather + addcmul (far cheaper than a (V, M, 3) batched matmul with K = 3).
            axes, scale, offset = self._axis_map(device)
            uvd = torch.addcmul(offset, torch.index_select(points, 1, axes), scale).view(M, V, 3)
            # Pixel of the nearest centre; a point on the far cube face (coordinate S - 1/2) stays in the last pixel.
            # Pixel arithmetic runs in float (exact below 2**24, float64 beyond) and is converted once.
            ftype = torch.float32 if n_pixels < (1 << 24) else torch.float64
            col = uvd[..., 0].add(0.5).floor_().clamp_(0, S - 1).to(ftype)  # (M, V)
            row = uvd[..., 1].add(0.5).floor_().clamp_(0, S - 1).to(ftype)
            key = uvd[..., 2].clamp(0.0, size).mul_(depth_scale).to(torch.int64)
            key.bitwise_left_shift_(id_bits).bitwise_or_(torch.arange(M, device=device)[:, None])
            base = torch.arange(V, device=device, dtype=ftype)[None, :] * (S * S)
            if batch is not None:
                base = base + batch[:, None].to(ftype) * (V * S * S)
            flat = torch.addcmul(base, row, torch.tensor(float(S), dtype=ftype, device=device)).add_(col).to(torch.int64)
            zbuf.scatter_reduce_(0, flat.view(-1), key.view(-1), reduce="amin", include_self=True)

        zbuf = zbuf[:n_pixels]
        if len(self._offsets) > 1 and M > 0:
            zbuf = self._fill_holes(zbuf.view(B * V, S, S), depth_bits + id_bits).view(-1)
        empty = zbuf == _INT64_MAX
        point = (zbuf & ((1 << id_bits) - 1)).masked_fill_(empty, M)  # id M = the background row
        depth = ((zbuf >> id_bits) & ((1 << depth_bits) - 1)).to(torch.float32).mul_(1.0 / depth_scale).masked_fill_(empty, BACKGROUND_DEPTH)
        # Per-point feature table (7, M+1) in channel order, last column = background; its depth row is a
        # placeholder (depth depends on the view and is decoded from the key above).
        table = torch.empty(NUM_CHANNELS, M + 1, dtype=torch.float32, device=device)
        table[0:3, :M] = colors.T
        table[4:7, :M] = points.T
        table[:, M] = torch.tensor(_background_vector(), dtype=torch.float32, device=device)
        point = point.view(B * V, S * S)
        out = torch.empty(B * V, NUM_CHANNELS, S * S, dtype=torch.float32, device=device)
        for bv in range(B * V):  # one gather per image, straight into the (7, S*S) output layout
            torch.index_select(table, 1, point[bv], out=out[bv])
        out[:, 3] = depth.view(B * V, S * S)
        return out.view(B, V, NUM_CHANNELS, S, S)

    # ---------------------------------------------------------------- moving a rendered cloud
    def view_pixel_shifts(self, cells) -> list[tuple[int, int]]:
        """A move of the cloud by whole grid cells (3,) along world x, y, z -> per view the (d_col, d_row)
        its image moves by, in pixels."""
        return [(int(cells[v.col_axis]) * v.col_sign, int(cells[v.row_axis]) * v.row_sign) for v in self.views]

    def shift_pixels(self, images: torch.Tensor, cells, fill) -> torch.Tensor:
        """Per-view images (V, ..., S, S) moved as the views move when the cloud moves by `cells` (3,)
        whole grid cells; pixels that nothing moves onto take `fill` (broadcast to one view's (..., S, S))."""
        S = self.image_size
        out = torch.empty_like(images)
        out[...] = torch.as_tensor(fill, dtype=images.dtype, device=images.device)
        for v, (dc, dr) in enumerate(self.view_pixel_shifts(cells)):
            if abs(dc) < S and abs(dr) < S:
                out[v, ..., max(dr, 0) : S + min(dr, 0), max(dc, 0) : S + min(dc, 0)] = \
                    images[v, ..., max(-dr, 0) : S + min(-dr, 0), max(-dc, 0) : S + min(-dc, 0)]
        return out

    def shift(self, views: torch.Tensor, cells) -> torch.Tensor:
        """(V, 7, S, S) views of a cloud -> the views of that cloud moved by `cells` (3,) whole grid
        cells (pixel_size_m each) along world x, y, z: every pixel moves, its depth and xyz follow.

        Equal to rendering the moved cloud, except that what the move would bring in from outside
        the cube is not in the views, and a point that leaves through a view's near face leaves a hole
        instead of uncovering the one behind it."""
        cells = [int(c) for c in cells]
        background = torch.tensor(_background_vector(), dtype=views.dtype, device=views.device)[:, None, None]  # (7, 1, 1)
        moved = self.shift_pixels(views, cells, background)  # (V, 7, S, S)
        d = self.pixel_size_m
        # per view, what the move adds to its depth and to x, y, z (m); masks instead of indexing:
        # the same sums, without a gather and scatter per channel and view
        offsets = torch.tensor([[view.depth_sign * cells[view.depth_axis] * d, *(c * d for c in cells)] for view in self.views],
                               dtype=views.dtype, device=views.device)[:, :, None, None]  # (V, 4, 1, 1)
        hit = moved[:, 3:4] >= 0  # (V, 1, S, S) a point, not background
        moved[:, 3:] = torch.where(hit, moved[:, 3:] + offsets, moved[:, 3:])
        depth = moved[:, 3:4]
        gone = hit & ((depth < 0) | (depth > self.workspace.size))  # left through a near or far face
        return torch.where(gone, background, moved)


def pixel_index(uv) -> torch.Tensor:
    """Float (col, row) -> the integer pixel that `render` puts such a point in: floor(uv + 0.5)
    (ties at exactly .5 go up; note torch.round / Python round would send them to the even pixel).
    Not clamped: a point on the far cube face has coordinate S - 1/2 and render clamps it to S - 1."""
    return torch.floor(torch.as_tensor(uv) + 0.5).to(torch.int64)


def _check_cloud(points: torch.Tensor, colors: torch.Tensor) -> None:
    if points.ndim != 2 or points.shape[1] != 3:
        raise ValueError(f"points must be (N, 3), got {tuple(points.shape)}")
    if colors.shape != points.shape:
        raise ValueError(f"colors {tuple(colors.shape)} must match points {tuple(points.shape)}")


def config_differences(expected: dict, actual: dict, tol: float = 1e-9) -> list[str]:
    """Human-readable differences between two renderer configs ([] = the same views).

    Numbers compare with an absolute tolerance `tol` (JSON round trips are exact, this only forgives
    float noise from other writers)."""
    diffs: list[str] = []

    def walk(a, b, path):
        if isinstance(a, dict) and isinstance(b, dict):
            for k in sorted(set(a) | set(b)):
                if k not in a or k not in b:
                    diffs.append(f"{path + k}: {'missing' if k not in b else 'unexpected'}")
                else:
                    walk(a[k], b[k], f"{path}{k}.")
        elif isinstance(a, (list, tuple)) and isinstance(b, (list, tuple)) and len(a) == len(b):
            for i, (x, y) in enumerate(zip(a, b)):
                walk(x, y, f"{path}{i}.")
        elif isinstance(a, (int, float)) and isinstance(b, (int, float)) and not isinstance(a, bool) and not isinstance(b, bool):
            if not math.isclose(a, b, rel_tol=0.0, abs_tol=tol):
                diffs.append(f"{path.rstrip('.')}: expected {a}, got {b}")
        elif a != b:
            diffs.append(f"{path.rstrip('.')}: expected {a!r}, got {b!r}")

    walk(expected, actual, "")
    return diffs


def stack_views(views) -> np.ndarray:
    """(V, 7, S, S) -> (V*S, S, 7) float32: the views stacked vertically, channels last (the 32FC7 image)."""
    v = torch.as_tensor(views).detach().to("cpu", torch.float32)
    V, C, S, _ = v.shape
    return v.permute(0, 2, 3, 1).reshape(V * S, S, C).contiguous().numpy()


def unstack_views(image: np.ndarray, num_views: int = len(VIEWS)) -> torch.Tensor:
    """(V*S, S, 7) (a decoded 32FC7 /rvt/virtual_views image) -> (V, 7, S, S) float32 tensor."""
    a = torch.tensor(np.asarray(image, dtype=np.float32))  # a copy: decoded message buffers are read-only
    H, S, C = a.shape
    if H != num_views * S:
        raise ValueError(f"virtual views image is {H}x{S}; expected height {num_views} x width")
    return a.reshape(num_views, S, S, C).permute(0, 3, 1, 2).contiguous()


def rgb_mosaic(views) -> np.ndarray:
    """(V, 7, S, S) -> (S, V*S, 3) uint8: the views' RGB side by side in VIEWS order (for people)."""
    v = torch.as_tensor(views).detach().to("cpu", torch.float32)
    rgb = (v[:, :3].clamp(0, 1) * 255 + 0.5).to(torch.uint8)  # (V, 3, S, S)
    return rgb.permute(2, 0, 3, 1).reshape(v.shape[2], -1, 3).contiguous().numpy()


def depth_mosaic(views) -> np.ndarray:
    """(V, 7, S, S) -> (S, V*S) uint8 for people: per view, the nearest point 255 and the farthest 55;
    background 0."""
    v = torch.as_tensor(views).detach().to("cpu", torch.float32)
    d = v[:, 3]
    out = torch.zeros_like(d)
    for k in range(d.shape[0]):
        valid = d[k] >= 0
        if bool(valid.any()):
            near, far = float(d[k][valid].min()), float(d[k][valid].max())
            out[k][valid] = 255 - (d[k][valid] - near) / max(far - near, 1e-9) * 200
    return out.round().to(torch.uint8).permute(1, 0, 2).reshape(d.shape[1], -1).contiguous().numpy()
