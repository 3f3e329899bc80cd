"""From per-view translation heatmaps to one 3D point in the workspace.

The objective is the official RVT one: over a grid of S pixel-centre points per world axis
(S = image_size, S**3 points), pick the point with the highest mean over views of the per-view
softmax probability at the pixel the point projects to.

Each of the five views is orthographic and axis-aligned, so its probability depends on only two
world coordinates (top: x, y; front/back: y, z; left/right: x, z). The score of grid point
(i, j, k) is therefore a sum of three 2D tables,

    score[i, j, k] = A_yz[j, k] + A_xz[i, k] + A_xy[i, j]      (divided by the number of views)

and its argmax needs no S**3 array: an upper bound per (i, j),
    bound[i, j] = max_k A_yz[j, k] + max_k A_xz[i, k] + A_xy[i, j],
prunes almost every column; the few surviving (i, j) columns are scored exactly over k. Extra
memory is O(S**2) (a few MB at S = 220) instead of the 2.5 GB of cached indices in the official code.

Sub-voxel refinement: a heatmap trained against a Gaussian target has log-probabilities that are
locally quadratic, so a parabola through the logits at the winning pixel and its two neighbours
(per image axis, per view) gives the sub-pixel peak; the offsets are averaged per world axis over
the views that see that axis.
"""
from __future__ import annotations

from dataclasses import dataclass

import torch

from rvt_ros.core.workspace import VIEWS, View, Workspace

_AXIS_PAIRS = ((1, 2), (0, 2), (0, 1))  # yz, xz, xy: the order of the sum above
_BLOCK_COLUMNS = 2048  # (i, j) columns scored per block: 2048 * S floats = 1.8 MB at S = 220
_BLOCK_SLAB = 8  # x-slabs of the dense fallback: 8 * S * S floats = 1.5 MB at S = 220


@dataclass
class DecodedPoint:
    point: torch.Tensor  # (3,) world point, metres (refined)
    voxel: tuple[int, int, int]  # grid index (i, j, k) of the argmax along world x, y, z
    score: float  # mean over views of the softmax probability at the argmax voxel, in [0, 1]


def _renderer_geometry(renderer) -> tuple[Workspace, int, tuple[View, ...]]:
    views = getattr(renderer, "views", VIEWS)
    by_name = {v.name: v for v in VIEWS}
    views = tuple(by_name[v] if isinstance(v, str) else v for v in views)
    return renderer.workspace, int(renderer.image_size), views


def voxel_size_m(renderer) -> float:
    workspace, size, _ = _renderer_geometry(renderer)
    return workspace.size / size


def project_to_pixels(points: torch.Tensor, workspace: Workspace, image_size: int, views=VIEWS) -> torch.Tensor:
    """(N, 3) world points, metres -> (V, N, 2) float pixel (col, row); integer = pixel centre.

    Pixel k along an image axis covers [lo + k*d, lo + (k+1)*d) of the world axis (d = size/S),
    mirrored when the view's sign for that axis is -1 (core.workspace)."""
    points = torch.as_tensor(points, dtype=torch.float64)
    lower = torch.as_tensor(workspace.lower, dtype=torch.float64)
    cell = (points - lower) / (workspace.size / image_size)  # (N, 3) continuous cell coordinate
    out = []
    for v in views:
        col = cell[:, v.col_axis] - 0.5 if v.col_sign > 0 else image_size - cell[:, v.col_axis] - 0.5
        row = cell[:, v.row_axis] - 0.5 if v.row_sign > 0 else image_size - cell[:, v.row_axis] - 0.5
        out.append(torch.stack([col, row], dim=-1))
    return torch.stack(out).float()


def _view_in_world_order(probs: torch.Tensor, view: View) -> tuple[tuple[int, int], torch.Tensor]:
    """(S, S) [row, col] image -> ((a, b), table[index along world a, index along world b]), a < b."""
    table = probs
    if view.row_sign < 0:
        table = table.flip(0)
    if view.col_sign < 0:
        table = table.flip(1)
    if view.row_axis < view.col_axis:
        return (view.row_axis, view.col_axis), table
    return (view.col_axis, view.row_axis), table.t()


def _pair_tables(probs: torch.Tensor, views) -> list[torch.Tensor]:
    """(V, S, S) probabilities -> [A_yz, A_xz, A_xy], each (S, S), summed over views of that pair."""
    size = probs.shape[-1]
    tables = {pair: torch.zeros(size, size, dtype=probs.dtype) for pair in _AXIS_PAIRS}
    for view_probs, view in zip(probs, views):
        pair, table = _view_in_world_order(view_probs, view)
        tables[pair] = tables[pair] + table
    return [tables[pair].contiguous() for pair in _AXIS_PAIRS]


def dense_scores(logits: torch.Tensor, renderer) -> torch.Tensor:
    """Brute force reference: (V, S, S) logits -> (S, S, S) summed probabilities [i, j, k] (x, y, z).

    Uses S**3 memory; for tests on small grids only. Same float summation order as the fast path."""
    _, _, views = _renderer_geometry(renderer)
    logits = logits.detach().float().cpu()
    probs = torch.softmax(logits.flatten(1), dim=1).view_as(logits)
    a_yz, a_xz, a_xy = _pair_tables(probs, views)
    return (a_yz[None, :, :] + a_xz[:, None, :]) + a_xy[:, :, None]


def argmax_voxel(logits: torch.Tensor, renderer) -> tuple[tuple[int, int, int], float]:
    """(V, S, S) logits -> (argmax grid index (i, j, k), summed probability there).

    Equal to ``dense_scores(...).argmax()`` (first index on exact ties) without the S**3 array."""
    _, size, views = _renderer_geometry(renderer)
    if logits.dim() != 3 or logits.shape[0] != len(views) or logits.shape[1:] != (size, size):
        raise ValueError(f"expected logits ({len(views)}, {size}, {size}), got {tuple(logits.shape)}")
    # 5 x S^2 values: the search is cheaper on the CPU than launching GPU kernels for it
    probs = torch.softmax(logits.detach().float().cpu().flatten(1), dim=1).view(logits.shape)
    a_yz, a_xz, a_xy = _pair_tables(probs, views)
    # bound[i, j] >= score[i, j, k] for every k, also in float: rounding is monotone and the sum
    # is done in the same order as the exact score.
    bound = (a_yz.amax(dim=1)[None, :] + a_xz.amax(dim=1)[:, None]) + a_xy  # (S, S) [i, j]
    bound_flat = bound.flatten()

    def score_columns(columns: torch.Tensor):  # (n,) sorted flat i*S+j -> (best value, flat i*S*S + j*S + k)
        i, j = columns // size, columns % size
        s = torch.add(a_yz[j], a_xz[i]).add_(a_xy[i, j][:, None])  # (n, S) over k
        row_best = s.amax(dim=1)
        best = row_best.max()
        row = int((row_best == best).nonzero()[0])  # first column in flat order that reaches it
        k = int(torch.argmax(s[row]))  # argmax returns the first maximal index
        return best, int(columns[row]) * size + k

    # A good first candidate from the most promising columns, then every column that could beat it.
    first = torch.topk(bound_flat, min(64, bound_flat.numel())).indices.sort().values
    best, best_flat = score_columns(first)
    survivors = (bound_flat >= best).nonzero().flatten()  # sorted, includes exact ties
    if survivors.numel() > size * size // 8:
        # flat heatmaps (e.g. an untrained model) prune little: score whole x-slabs without gathers
        slab_bound = bound.amax(dim=1)  # (S,) over i
        for start in range(0, size, _BLOCK_SLAB):
            slab_best = slab_bound[start : start + _BLOCK_SLAB].max()
            if slab_best < best or (slab_best == best and best_flat < start * size * size):
                continue  # cannot win, or can only tie with an earlier point (exact ties keep the first)
            slab = (a_yz[None, :, :] + a_xz[start : start + _BLOCK_SLAB, None, :]) + a_xy[start : start + _BLOCK_SLAB, :, None]
            value = slab.max()
            if value > best:  # a slab later in flat order only wins when strictly better
                best, best_flat = value, start * size * size + int(torch.argmax(slab))
            elif value == best:
                best_flat = min(best_flat, start * size * size + int(torch.argmax(slab)))
        survivors = survivors[:0]
    for start in range(0, survivors.numel(), _BLOCK_COLUMNS):
        value, flat = score_columns(survivors[start : start + _BLOCK_COLUMNS])
        if value > best or (value == best and flat < best_flat):
            best, best_flat = value, flat
    flat = best_flat
    return (flat // (size * size), (flat // size) % size, flat % size), float(best)


def _parabola_offset(left: float, centre: float, right: float) -> float:
    """Sub-sample peak of a parabola through 3 equally spaced samples, in [-0.5, 0.5]; 0 if not concave."""
    curvature = left - 2.0 * centre + right
    if not curvature < 0:
        return 0.0
    return max(-0.5, min(0.5, 0.5 * (left - right) / curvature))


def refine_voxel(logits: torch.Tensor, voxel: tuple[int, int, int], renderer) -> torch.Tensor:
    """(V, S, S) logits and the argmax voxel -> (3,) continuous grid index along x, y, z."""
    _, size, views = _renderer_geometry(renderer)
    lg = logits.detach().float().cpu()
    offsets = torch.zeros(3, dtype=torch.float64)
    counts = torch.zeros(3, dtype=torch.float64)
    for view_logits, view in zip(lg, views):
        col = voxel[view.col_axis] if view.col_sign > 0 else size - 1 - voxel[view.col_axis]
        row = voxel[view.row_axis] if view.row_sign > 0 else size - 1 - voxel[view.row_axis]
        if 0 < col < size - 1:
            o = _parabola_offset(*view_logits[row, col - 1 : col + 2].tolist())
            offsets[view.col_axis] += o * view.col_sign
            counts[view.col_axis] += 1
        if 0 < row < size - 1:
            o = _parabola_offset(*view_logits[row - 1 : row + 2, col].tolist())
            offsets[view.row_axis] += o * view.row_sign
            counts[view.row_axis] += 1
    index = torch.tensor(voxel, dtype=torch.float64)
    return index + offsets / counts.clamp(min=1)


def grid_index_to_world(index: torch.Tensor, renderer) -> torch.Tensor:
    """(..., 3) (continuous) grid index -> (..., 3) world point, metres: index k is the centre of cell k."""
    workspace, size, _ = _renderer_geometry(renderer)
    lower = torch.as_tensor(workspace.lower, dtype=torch.float64)
    return (lower + (torch.as_tensor(index, dtype=torch.float64) + 0.5) * (workspace.size / size)).float()


def decode_translation(logits: torch.Tensor, renderer, refine: bool = True) -> DecodedPoint:
    """(V, S, S) heatmap logits -> DecodedPoint (world point, voxel, score)."""
    voxel, summed = argmax_voxel(logits, renderer)
    index = refine_voxel(logits, voxel, renderer) if refine else torch.tensor(voxel, dtype=torch.float64)
    return DecodedPoint(grid_index_to_world(index, renderer), voxel, summed / logits.shape[0])


def heatmaps_to_point(logits: torch.Tensor, renderer, refine: bool = True) -> torch.Tensor:
    """(V, S, S) heatmap logits -> (3,) world point, metres; (B, V, S, S) -> (B, 3).

    renderer: anything with .workspace and .image_size (and optionally .views), e.g. OrthoRenderer."""
    if logits.dim() == 4:
        return torch.stack([decode_translation(one, renderer, refine).point for one in logits])
    return decode_translation(logits, renderer, refine).point
