"""OrthoRenderer on synthetic scenes with known answers (no ROS)."""
from __future__ import annotations

import json

import numpy as np
import pytest
import torch

from rvt_ros.core.workspace import VIEWS, Workspace
from rvt_ros.perception.render import BACKGROUND_DEPTH, BACKGROUND_RGB, BACKGROUND_XYZ, CHANNELS, OrthoRenderer, config_differences, pixel_index, rgb_mosaic, stack_views, unstack_views

WS = Workspace.sim_table()


def solid_cube(center, edge_m, step_m, color):
    """Points filling a solid cube (every face sampled densely), one colour."""
    ticks = np.linspace(-edge_m / 2, edge_m / 2, int(np.ceil(edge_m / step_m)) + 1)
    g = np.stack(np.meshgrid(ticks, ticks, ticks, indexing="ij"), -1).reshape(-1, 3) + np.asarray(center)
    return torch.tensor(g, dtype=torch.float32), torch.tensor(color, dtype=torch.float32).expand(len(g), 3).clone()


def background(views):
    bg = torch.tensor([BACKGROUND_RGB] * 3 + [BACKGROUND_DEPTH] + [BACKGROUND_XYZ] * 3)
    return views == bg.view(1, 7, 1, 1) if views.ndim == 4 else views == bg.view(1, 1, 7, 1, 1)


def test_shapes_and_channels():
    r = OrthoRenderer(WS, image_size=64)
    p, c = solid_cube((0.5, 0.1, 0.1), 0.04, 0.004, (1, 0, 0))
    out = r.render(p, c)
    assert out.shape == (5, 7, 64, 64) and out.dtype == torch.float32
    assert CHANNELS == ("r", "g", "b", "depth", "x", "y", "z")
    assert [v.name for v in r.views] == ["top", "front", "back", "left", "right"]


def pixel_centre(r, k: int) -> float:
    """World coordinate of the centre of the k-th pixel along an axis with sign +1, relative to lower."""
    return (k + 0.5) * r.pixel_size_m


@pytest.mark.parametrize("image_size,aligned", [(220, True), (220, False), (64, True), (64, False)])
def test_cube_colour_and_xyz_at_projected_centre(image_size, aligned):
    """A coloured cube shows its colour at project(center) in every view, and xyz within half a pixel:
    of the centre itself when the centre sits on a pixel centre (aligned), and of the pixel's own centre
    (so within one pixel of the cube's centre) anywhere else."""
    r = OrthoRenderer(WS, image_size=image_size)
    d = r.pixel_size_m
    if aligned:
        center = WS.lower + np.array([pixel_centre(r, int(k * image_size)) for k in (0.6, 0.45, 0.2)])
    else:
        center = np.array([0.61, -0.0713, 0.1234])
    half = 0.02
    p, c = solid_cube(center, 2 * half, d / 2, (0.2, 0.6, 0.9))
    out = r.render(p, c)
    uv, depth = r.project(torch.tensor(center, dtype=torch.float32)[None])
    pix = pixel_index(uv)
    for v, view in enumerate(VIEWS):
        col, row = pix[v, 0].tolist()
        value = out[v, :, row, col]
        assert torch.allclose(value[:3], torch.tensor([0.2, 0.6, 0.9])), view.name
        xyz = value[4:].numpy()
        pixel_world = r.unproject(pix[:, :1].float(), depth)[v, 0].numpy()  # world point of the pixel centre
        for axis in (view.col_axis, view.row_axis):
            assert abs(xyz[axis] - pixel_world[axis]) <= d / 2 + 1e-6, (view.name, axis)
            assert abs(xyz[axis] - center[axis]) <= (d / 2 if aligned else d) + 1e-6, (view.name, axis)
        # the visible surface is the cube's face nearest to the view, at depth(center) - half
        near_face = center[view.depth_axis] - view.depth_sign * half
        assert abs(xyz[view.depth_axis] - near_face) < 1e-5, view.name
        assert abs(float(value[3]) - (float(depth[v, 0]) - half)) < 1e-4, view.name


def test_orientation_matches_view_conventions():
    """Moving a point along +col_axis*col_sign moves it right; along +row_axis*row_sign moves it down."""
    r = OrthoRenderer(WS, image_size=100)
    c0 = np.asarray(WS.center)
    for v, view in enumerate(VIEWS):
        right = c0.copy()
        right[view.col_axis] += view.col_sign * 0.1
        down = c0.copy()
        down[view.row_axis] += view.row_sign * 0.1
        uv, _ = r.project(torch.tensor(np.stack([c0, right, down]), dtype=torch.float32))
        assert uv[v, 1, 0] - uv[v, 0, 0] == pytest.approx(0.1 / r.pixel_size_m, abs=1e-3)
        assert uv[v, 2, 1] - uv[v, 0, 1] == pytest.approx(0.1 / r.pixel_size_m, abs=1e-3)
    # the top view has +x at the top of the image, +y on the left; side views have +z up
    top = 0
    uv, _ = r.project(torch.tensor(np.array([c0 + [0.1, 0, 0], c0 + [0, 0.1, 0]]), dtype=torch.float32))
    assert uv[top, 0, 1] < 49.5 and uv[top, 1, 0] < 49.5
    uv, _ = r.project(torch.tensor(np.array([c0 + [0, 0, 0.1]]), dtype=torch.float32))
    assert all(uv[v, 0, 1] < 49.5 for v in range(1, 5))


def test_pixel_centres_and_edges():
    """Integer pixel coordinates are pixel centres; the cube's corners are the outer pixel edges."""
    r = OrthoRenderer(WS, image_size=10)
    uv, depth = r.project(torch.tensor(np.array([WS.lower, WS.upper]), dtype=torch.float32))
    assert torch.unique(uv.round(decimals=4)).tolist() == [-0.5, 9.5]
    assert torch.unique(depth.round(decimals=5)).tolist() == pytest.approx([0.0, WS.size])
    # a point at the centre of the pixel (3, 7) of the top view: x = upper - 7.5 d, y = upper - 3.5 d
    d = r.pixel_size_m
    p = torch.tensor([[WS.upper[0] - 7.5 * d, WS.upper[1] - 3.5 * d, WS.center[2]]], dtype=torch.float32)
    uv, _ = r.project(p)
    assert torch.allclose(uv[0, 0], torch.tensor([3.0, 7.0]), atol=1e-4)
    out = r.render(p, torch.ones(1, 3))
    assert out[0, 3, 7, 3] >= 0 and int((out[0, 3] >= 0).sum()) == 1


def test_nearer_point_occludes_farther_on_same_ray():
    r = OrthoRenderer(WS, image_size=50)
    c0 = np.asarray(WS.center) + r.pixel_size_m * np.array([0.2, 0.3, 0.1])  # off the pixel boundaries
    for v, view in enumerate(VIEWS):
        near = c0.copy()
        near[view.depth_axis] -= view.depth_sign * 0.1  # toward the view's near face
        far = c0.copy()
        far[view.depth_axis] += view.depth_sign * 0.1
        for order in ((near, far), (far, near)):  # the input order must not matter
            colors = [(1, 0, 0), (0, 0, 1)] if order[0] is near else [(0, 0, 1), (1, 0, 0)]
            out = r.render(torch.tensor(np.stack(order), dtype=torch.float32), torch.tensor(colors, dtype=torch.float32))
            uv, depth = r.project(torch.tensor(near, dtype=torch.float32)[None])
            col, row = pixel_index(uv[v, 0]).tolist()
            assert out[v, :3, row, col].tolist() == [1, 0, 0], view.name
            assert float(out[v, 3, row, col]) == pytest.approx(float(depth[v, 0]), abs=1e-5)
            assert torch.allclose(out[v, 4:, row, col], torch.tensor(near, dtype=torch.float32), atol=1e-6)


def test_points_outside_workspace_never_appear():
    r = OrthoRenderer(WS, image_size=40)
    g = torch.Generator().manual_seed(1)
    lo, hi = torch.tensor(WS.lower, dtype=torch.float32), torch.tensor(WS.upper, dtype=torch.float32)
    p = torch.rand(5000, 3, generator=g) * (hi - lo + 0.4) + lo - 0.2
    outside = ~((p >= lo) & (p <= hi)).all(1)
    p[outside.nonzero()[:3, 0]] = float("nan")  # NaNs are outside too
    colors = torch.where(outside[:, None], torch.tensor([1.0, 0.0, 1.0]), torch.tensor([0.0, 1.0, 0.0]))
    out = r.render(p, colors)
    hit = out[:, 3] >= 0
    assert hit.any()
    assert torch.all(out[:, 0][hit] == 0) and torch.all(out[:, 1][hit] == 1)  # only green (inside) points
    xyz = out[:, 4:].permute(0, 2, 3, 1)[hit]
    assert torch.all((xyz >= lo) & (xyz <= hi))
    # only outside points -> pure background
    assert background(r.render(p[outside], colors[outside])).all()


def test_empty_cloud_renders_pure_background():
    r = OrthoRenderer(WS, image_size=32)
    out = r.render(torch.zeros(0, 3), torch.zeros(0, 3))
    assert out.shape == (5, 7, 32, 32) and background(out).all()
    out = r.render_batch([torch.zeros(0, 3), torch.zeros(0, 3)], [torch.zeros(0, 3), torch.zeros(0, 3)])
    assert out.shape == (2, 5, 7, 32, 32) and background(out).all()


def test_project_render_consistency_random_cloud():
    """Every rendered pixel holds a point that projects into it, with that point's depth, and is the
    nearest of all points projecting there."""
    r = OrthoRenderer(WS, image_size=30)
    g = torch.Generator().manual_seed(2)
    lo = torch.tensor(WS.lower, dtype=torch.float32)
    p = torch.rand(3000, 3, generator=g) * WS.size + lo
    c = torch.rand(3000, 3, generator=g)
    out = r.render(p, c)
    uv, depth = r.project(p)
    pix = torch.floor(uv + 0.5).long().clamp(0, 29)
    for v in range(5):
        flat = pix[v, :, 1] * 30 + pix[v, :, 0]
        best = torch.full((900,), float("inf")).scatter_reduce(0, flat, depth[v], reduce="amin")
        rendered = out[v, 3].flatten()
        hit = rendered >= 0
        assert torch.equal(hit, torch.isfinite(best))
        assert torch.allclose(rendered[hit], best[hit], atol=1e-6)
        # the rendered xyz, projected again, lands in the same pixel with the same depth
        xyz = out[v, 4:].flatten(1).T[hit]
        uv2, d2 = r.project(xyz)
        assert torch.equal((torch.floor(uv2[v] + 0.5).long().clamp(0, 29) * torch.tensor([1, 30])).sum(1), hit.nonzero()[:, 0])
        assert torch.allclose(d2[v], rendered[hit], atol=1e-5)


def test_batched_matches_single_and_padded():
    r = OrthoRenderer(WS, image_size=24)
    g = torch.Generator().manual_seed(3)
    lo = torch.tensor(WS.lower, dtype=torch.float32)
    clouds = [torch.rand(n, 3, generator=g) * WS.size + lo for n in (400, 0, 900)]
    colors = [torch.rand(len(p), 3, generator=g) for p in clouds]
    batch = r.render_batch(clouds, colors)
    assert batch.shape == (3, 5, 7, 24, 24)
    for i in range(3):
        assert torch.equal(batch[i], r.render(clouds[i], colors[i]))
    padded = torch.full((3, 900, 3), 5.0)  # padding far away, but masked anyway
    padded_c = torch.zeros(3, 900, 3)
    mask = torch.zeros(3, 900, dtype=torch.bool)
    for i, (p, c) in enumerate(zip(clouds, colors)):
        padded[i, : len(p)], padded_c[i, : len(p)], mask[i, : len(p)] = p, c, True
    assert torch.equal(r.render_batch(padded, padded_c, mask), batch)


def test_splat_fills_holes_but_never_overrides_direct_hits():
    r0 = OrthoRenderer(WS, image_size=40)
    r1 = OrthoRenderer(WS, image_size=40, splat_radius_px=1)
    d = r0.pixel_size_m
    c0 = np.asarray(WS.center) + d / 2  # on a pixel centre
    # a sparse grid on the top view (every other pixel), plus one far point in a gap pixel
    ticks = np.arange(-6, 7, 2) * d
    grid = np.stack(np.meshgrid(ticks, ticks), -1).reshape(-1, 2)
    pts = np.column_stack([c0[0] + grid[:, 0], c0[1] + grid[:, 1], np.full(len(grid), c0[2] + 0.1)])
    gap = np.array([[c0[0] + d, c0[1] + d, c0[2] - 0.2]])  # far below: hit directly, must stay visible
    p = torch.tensor(np.vstack([pts, gap]), dtype=torch.float32)
    c = torch.tensor([[1.0, 1.0, 1.0]] * len(pts) + [[1.0, 0.0, 0.0]], dtype=torch.float32)
    out0, out1 = r0.render(p, c)[0], r1.render(p, c)[0]
    assert int((out1[3] >= 0).sum()) > int((out0[3] >= 0).sum())  # holes filled
    direct = out0[3] >= 0
    assert torch.equal(out1[:, direct], out0[:, direct])  # direct hits unchanged (incl. the far red point)
    uv, _ = r0.project(p[-1:])
    col, row = pixel_index(uv[0, 0]).tolist()
    assert out1[:3, row, col].tolist() == [1, 0, 0]


def test_uint8_like_and_numpy_inputs_and_unproject():
    r = OrthoRenderer(WS, image_size=20)
    p = np.asarray([WS.center], dtype=np.float64)
    out = r.render(p, np.array([[0.5, 0.5, 0.5]]))
    assert int((out[:, 3] >= 0).sum()) == 5
    uv, depth = r.project(torch.tensor(p, dtype=torch.float32))
    back = r.unproject(uv, depth)
    assert torch.allclose(back, torch.tensor(p, dtype=torch.float32).expand(5, 1, 3), atol=1e-6)
    # batched project: (B, N, 3) -> (B, V, N, 2)
    uvb, db = r.project(torch.zeros(2, 4, 3))
    assert uvb.shape == (2, 5, 4, 2) and db.shape == (2, 5, 4)


def test_config_round_trip_and_mismatch():
    r = OrthoRenderer(Workspace((0.5, 0.1, 0.3), 0.7), image_size=110, splat_radius_px=1)
    cfg = json.loads(json.dumps(r.to_config()))
    r2 = OrthoRenderer.from_config(cfg)
    assert r2.to_config() == r.to_config() and config_differences(r.to_config(), cfg) == []
    other = OrthoRenderer(Workspace((0.5, 0.1, 0.3), 0.7), image_size=220).to_config()
    assert any("image_size" in d for d in config_differences(r.to_config(), other))
    for bad in ({}, {"workspace": {"center": [0, 0], "size": 1}, "image_size": 10}, {**cfg, "views": ["top"]}, {**cfg, "depth": "z"}, {**cfg, "image_size": -3}):
        with pytest.raises(ValueError):
            OrthoRenderer.from_config(bad)


def test_stack_unstack_and_mosaic():
    r = OrthoRenderer(WS, image_size=16)
    p, c = solid_cube(WS.center, 0.1, 0.01, (1, 0.5, 0))
    views = r.render(p, c)
    img = stack_views(views)
    assert img.shape == (80, 16, 7)
    assert np.array_equal(img[16:32, :, 4], views[1, 4].numpy())  # second block = front view, channel x
    assert torch.equal(unstack_views(img), views)
    mosaic = rgb_mosaic(views)
    assert mosaic.shape == (16, 80, 3) and mosaic.dtype == np.uint8
    assert tuple(mosaic[8, 8]) == (255, 128, 0)


@pytest.mark.parametrize("radius", [1, 2])
def test_splat_matches_brute_force_reference(radius):
    """Every pixel: its nearest direct point if any, else the best (disc ring, depth) over the points
    of the pixels within the splat disc (a Python reference over pixels and points)."""
    from rvt_ros.perception.render import _splat_offsets

    S, n = 12, 40
    r = OrthoRenderer(WS, image_size=S, splat_radius_px=radius)
    g = torch.Generator().manual_seed(5)
    p = torch.rand(n, 3, generator=g) * WS.size + torch.tensor(WS.lower, dtype=torch.float32)
    out = r.render(p, torch.rand(n, 3, generator=g))
    uv, d = r.project(p)
    pix = pixel_index(uv).clamp(0, S - 1).tolist()
    for v in range(5):
        for row in range(S):
            for col in range(S):
                candidates = [
                    ((ring, float(d[v, i])), i)
                    for dc, dr, ring in _splat_offsets(radius)
                    for i in range(n)
                    if pix[v][i] == [col - dc, row - dr]
                ]
                if not candidates:
                    assert out[v, 3, row, col] == BACKGROUND_DEPTH
                else:
                    (_, depth), i = min(candidates)
                    assert float(out[v, 3, row, col]) == pytest.approx(depth, abs=1e-5)
                    assert torch.equal(out[v, 4:, row, col], p[i])


@pytest.mark.parametrize("cells", [(4, 4, 4), (-4, -4, -4), (3, -2, 5)])
def test_shifting_views_equals_rendering_the_moved_cloud(cells):
    r = OrthoRenderer(WS, image_size=64, splat_radius_px=1)
    rng = np.random.default_rng(1)
    points = torch.tensor(np.asarray(WS.center) + rng.uniform(-0.25, 0.25, (6000, 3)) * WS.size, dtype=torch.float32)
    colors = torch.tensor(rng.uniform(0, 1, (6000, 3)), dtype=torch.float32)
    views = r.render(points, colors)
    moved = points + torch.tensor(cells, dtype=torch.float32) * r.pixel_size_m
    torch.testing.assert_close(r.shift(views, cells), r.render(moved, colors), atol=1e-5, rtol=0)
    assert not torch.equal(r.shift(views, cells), views)


def test_a_shift_drops_what_leaves_the_cube():
    r = OrthoRenderer(WS, image_size=32)
    d = r.pixel_size_m
    # one point 1.5 cells below the top face: moved up 2 cells it leaves through the top view's near face
    p = torch.tensor([[WS.center[0], WS.center[1], WS.upper[2] - 1.5 * d]], dtype=torch.float32)
    moved = r.shift(r.render(p, torch.ones(1, 3)), (0, 0, 2))
    assert background(moved).all()
    # moved by a whole cube along x it leaves the views that see x (top, left, right) and those that look along it
    assert background(r.shift(r.render(p, torch.ones(1, 3)), (32, 0, 0))).all()
