"""Heatmap decoding: the fast argmax equals brute force; refined points land within a voxel."""
import numpy as np
import pytest
import torch

from rvt_ros.core.workspace import Workspace
from rvt_ros.perception.render import OrthoRenderer
from rvt_ros.policy import decode


def blob_logits(renderer, point, sigma_px=1.5):
    """Log-Gaussian heatmaps (V, S, S) around the projections of one 3D point."""
    uv, _ = renderer.project(torch.as_tensor(point, dtype=torch.float64)[None])
    S = renderer.image_size
    coords = torch.arange(S, dtype=torch.float64)
    col, row = uv[:, 0, 0], uv[:, 0, 1]
    d2 = (coords[None, :, None] - row[:, None, None]) ** 2 + (coords[None, None, :] - col[:, None, None]) ** 2
    return (-d2 / (2 * sigma_px**2)).float()


@pytest.fixture
def ws():
    return Workspace(center=(0.5, -0.1, 0.3), size=0.6)


@pytest.mark.parametrize("size", [5, 8, 13])
def test_argmax_equals_brute_force(ws, size):
    r = OrthoRenderer(ws, image_size=size)
    gen = torch.Generator().manual_seed(size)
    for trial in range(30):
        # low amplitudes prune little (the dense slab path), high ones prune almost everything
        scale = 1e-4 if trial < 5 else 0.5 + trial / 5
        logits = torch.randn(5, size, size, generator=gen) * scale
        dense = decode.dense_scores(logits, r)
        expected = np.unravel_index(int(dense.argmax()), dense.shape)
        voxel, score = decode.argmax_voxel(logits, r)
        assert voxel == tuple(int(e) for e in expected)
        assert score == pytest.approx(float(dense.max()), rel=1e-6)


def test_argmax_on_ties_equals_brute_force(ws):
    r = OrthoRenderer(ws, image_size=6)
    logits = torch.zeros(5, 6, 6)  # every point ties: dense argmax is the first index
    assert decode.argmax_voxel(logits, r)[0] == (0, 0, 0)
    logits[0, 2, 3] = 5.0  # top view only: a whole column ties; first k wins
    dense = decode.dense_scores(logits, r)
    expected = tuple(int(e) for e in np.unravel_index(int(dense.argmax()), dense.shape))
    assert decode.argmax_voxel(logits, r)[0] == expected


def test_dense_scores_follow_renderer_projection(ws):
    """The score grid is indexed by world x, y, z: a blob at a voxel centre peaks at that voxel."""
    S = 9
    r = OrthoRenderer(ws, image_size=S)
    rng = np.random.default_rng(0)
    for _ in range(10):
        ijk = rng.integers(0, S, 3)
        point = decode.grid_index_to_world(torch.tensor(ijk), r)
        dense = decode.dense_scores(blob_logits(r, point, sigma_px=0.7), r)
        assert tuple(np.unravel_index(int(dense.argmax()), dense.shape)) == tuple(ijk)


def test_project_to_pixels_agrees_with_renderer(ws):
    r = OrthoRenderer(ws, image_size=37)
    pts = torch.as_tensor(ws.lower + np.random.default_rng(1).uniform(0, ws.size, (50, 3)), dtype=torch.float32)
    uv, _ = r.project(pts)
    torch.testing.assert_close(decode.project_to_pixels(pts, ws, 37), uv.float(), atol=1e-3, rtol=0)


@pytest.mark.parametrize("size", [32, 110])
def test_gaussian_blobs_decode_within_one_voxel(ws, size):
    r = OrthoRenderer(ws, image_size=size)
    voxel = ws.size / size
    rng = np.random.default_rng(size)
    errors_raw, errors_refined = [], []
    for _ in range(20):
        point = ws.lower + voxel + rng.uniform(0, ws.size - 2 * voxel, 3)  # not on the outermost voxels
        logits = blob_logits(r, point)
        refined = decode.heatmaps_to_point(logits, r).double().numpy()
        raw = decode.heatmaps_to_point(logits, r, refine=False).double().numpy()
        assert np.all(np.abs(refined - point) <= voxel)
        errors_refined.append(np.abs(refined - point).max())
        errors_raw.append(np.abs(raw - point).max())
    # refinement recovers the sub-voxel offset that the grid alone loses
    assert np.mean(errors_refined) < 0.1 * voxel
    assert np.mean(errors_refined) < 0.5 * np.mean(errors_raw)


def test_batched_and_bad_shapes(ws):
    r = OrthoRenderer(ws, image_size=16)
    p1, p2 = ws.lower + 0.2, ws.lower + 0.4
    batch = torch.stack([blob_logits(r, p1), blob_logits(r, p2)])
    out = decode.heatmaps_to_point(batch, r)
    assert out.shape == (2, 3)
    np.testing.assert_allclose(out.numpy(), np.stack([p1, p2]), atol=ws.size / 16)
    with pytest.raises(ValueError):
        decode.heatmaps_to_point(torch.zeros(4, 16, 16), r)
    d = decode.decode_translation(blob_logits(r, p1), r)
    assert 0 < d.score <= 1
