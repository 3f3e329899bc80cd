"""The demo's pictures: the camera contact sheet, one figure per decision (views, heatmaps, the
predicted keyframe) and the episode GIF."""
from __future__ import annotations

from pathlib import Path

import imageio.v2 as imageio
import numpy as np
from matplotlib import colormaps
from matplotlib.figure import Figure
from PIL import Image, ImageDraw

_VIEW_NAMES = ("top", "front", "back", "left", "right")


def contact_sheet(frames: dict, cameras, path: Path, title: str) -> None:
    """2 x len(cameras) grid: RGB on top, depth (metres, NaN grey) below."""
    fig = Figure(figsize=(3.2 * len(cameras), 6.4))
    axes = fig.subplots(2, len(cameras), squeeze=False)
    cmap = colormaps["viridis"].copy()
    cmap.set_bad("0.6")
    for i, name in enumerate(cameras):
        axes[0, i].imshow(frames[(name, "color")])
        axes[0, i].set_title(name)
        depth = np.ma.masked_invalid(frames[(name, "depth")])
        im = axes[1, i].imshow(depth, cmap=cmap)
        fig.colorbar(im, ax=axes[1, i], fraction=0.046, label="depth (m)")
        for ax in axes[:, i]:
            ax.set_xticks([]), ax.set_yticks([])
    fig.suptitle(title)
    fig.tight_layout()
    fig.savefig(path, dpi=110)


def step_figure(views: np.ndarray, heatmaps: np.ndarray | None, uv: np.ndarray | None, path: Path, title: str) -> None:
    """views (5S, S, 3) uint8 RGB of the stacked views; heatmaps (5S, S) in [0, 1] or None; uv (5, 2) pixel
    (col, row) of the predicted keyframe per view or None. Row 1: RGB + keyframe; row 2: heatmap
    over the RGB + keyframe."""
    S = views.shape[1]
    V = views.shape[0] // S
    fig = Figure(figsize=(2.6 * V, 5.6))
    axes = fig.subplots(2, V, squeeze=False)
    for v in range(V):
        rgb = views[v * S:(v + 1) * S, :, :3].astype(np.float32) / 255.0
        axes[0, v].imshow(rgb)
        axes[0, v].set_title(_VIEW_NAMES[v] if v < len(_VIEW_NAMES) else f"view {v}")
        axes[1, v].imshow(rgb.mean(-1), cmap="gray", vmin=0, vmax=1)
        if heatmaps is not None:
            axes[1, v].imshow(heatmaps[v * S:(v + 1) * S], cmap="inferno", alpha=0.65, vmin=0, vmax=1)
        for ax in axes[:, v]:
            if uv is not None and np.all(np.isfinite(uv[v])):
                ax.plot(uv[v, 0], uv[v, 1], marker="x", color="cyan", markersize=10, mew=2.5)
            ax.set_xlim(-0.5, S - 0.5), ax.set_ylim(S - 0.5, -0.5)
            ax.set_xticks([]), ax.set_yticks([])
    axes[1, 0].set_ylabel("heatmap" if heatmaps is not None else "no heatmap received")
    fig.suptitle(title, fontsize=9)
    fig.tight_layout()
    fig.savefig(path, dpi=100)


def write_gif(frames: list[tuple[float, np.ndarray]], path: Path, max_frames: int = 600) -> int:
    """Front-camera frames (stamp s, rgb) in stamp order -> an animated GIF at their sim rate."""
    frames = sorted({round(t, 6): f for t, f in frames}.items())
    if not frames:
        return 0
    step = max(1, len(frames) // max_frames)
    frames = frames[::step]
    dt = np.median(np.diff([t for t, _ in frames])) if len(frames) > 1 else 0.2
    imageio.mimsave(path, [_captioned(f, f"t = {t:.1f} s") for t, f in frames], duration=float(dt) * step, loop=0)
    return len(frames)


def _captioned(rgb: np.ndarray, text: str) -> np.ndarray:
    """The frame at twice its size with the sim time written in (GIF writers also merge identical
    frames, which would hide a still arm's time passing)."""
    img = Image.fromarray(np.kron(rgb, np.ones((2, 2, 1), dtype=np.uint8)))
    draw = ImageDraw.Draw(img)
    draw.rectangle((0, 0, 8 * len(text) + 6, 14), fill=(0, 0, 0))
    draw.text((3, 2), text, fill=(255, 255, 255))
    return np.asarray(img)
