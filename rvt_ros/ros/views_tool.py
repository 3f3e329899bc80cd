"""`rvt-ros views`: a PNG of the 5 virtual views (RGB on top, depth below), from the live
/rvt/virtual_views topic or from a recorded bag.

    rvt-ros views [--out views.png] [--topic /rvt/virtual_views] [--timeout 30]
    rvt-ros views --bag BAG_DIR [--index N] [--out views.png]

Each panel is titled with its view name and the world axes that point right and down in it, so the
orientation can be checked against rvt_ros.core.workspace.VIEWS at a glance. Depth: near =
bright; background black.
"""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np
from matplotlib.figure import Figure

from rvt_ros.core import topics
from rvt_ros.core.images import decode_image
from rvt_ros.core.workspace import VIEWS
from rvt_ros.perception.render import depth_mosaic, rgb_mosaic, unstack_views

_AXIS = "xyz"


def axis_label(axis: int, sign: int) -> str:
    return ("+" if sign > 0 else "-") + _AXIS[axis]


def write_png(views, path: str | Path, title: str = "") -> Path:
    """views (V, 7, S, S) -> a PNG of RGB (top row) and depth (bottom row) per view, labelled."""
    V = views.shape[0]
    S = views.shape[-1]
    rgb = rgb_mosaic(views)
    depth = depth_mosaic(views)
    fig = Figure(figsize=(2.6 * V, 6.2))
    axes = fig.subplots(2, V, squeeze=False)
    for v in range(V):
        view = VIEWS[v]
        axes[0, v].imshow(rgb[:, v * S : (v + 1) * S], interpolation="nearest")
        axes[0, v].set_title(f"{view.name}\nright {axis_label(view.col_axis, view.col_sign)}, down {axis_label(view.row_axis, view.row_sign)}", fontsize=9)
        axes[1, v].imshow(depth[:, v * S : (v + 1) * S], cmap="gray", vmin=0, vmax=255, interpolation="nearest")
        axes[1, v].set_title(f"depth (looking {axis_label(view.depth_axis, view.depth_sign)})", fontsize=8)
        for a in axes[:, v]:
            a.set_xticks([])
            a.set_yticks([])
    if title:
        fig.suptitle(title, fontsize=10)
    fig.tight_layout()
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=100)
    return path


def views_from_bag(bag: str | Path, topic: str = topics.VIRTUAL_VIEWS, index: int = -1) -> tuple[np.ndarray, float]:
    """The index-th (default: last) image of `topic` in a rosbag2 folder -> (image (V*S, S, C), stamp s)."""
    from rosbags.highlevel import AnyReader  # lazy: rosbags only with --bag

    with AnyReader([Path(bag)]) as reader:
        connections = [c for c in reader.connections if c.topic == topic]
        if not connections:
            raise ValueError(f"bag {bag} has no topic {topic} (topics: {sorted({c.topic for c in reader.connections})})")
        messages = list(reader.messages(connections=connections))
        if not messages:
            raise ValueError(f"bag {bag}: {topic} has no messages")
        try:
            connection, _, raw = messages[index]
        except IndexError:
            raise ValueError(f"bag {bag}: {topic} has {len(messages)} messages, no index {index}") from None
        msg = reader.deserialize(raw, connection.msgtype)
    if not msg.encoding.startswith("32FC"):
        raise ValueError(f"{topic}: encoding {msg.encoding!r} is not 32FC<n>")
    image = decode_image(msg)
    return image.reshape(msg.height, msg.width, -1), msg.header.stamp.sec + msg.header.stamp.nanosec * 1e-9


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="rvt-ros views", description=__doc__.split("\n\n")[0])
    ap.add_argument("--out", default="views.png", help="PNG to write (default views.png)")
    ap.add_argument("--topic", default=topics.VIRTUAL_VIEWS)
    ap.add_argument("--timeout", type=float, default=30.0, help="seconds to wait for a live message")
    ap.add_argument("--bag", help="read from this rosbag2 folder instead of the live topic")
    ap.add_argument("--index", type=int, default=-1, help="which message of the bag (default: the last)")
    args = ap.parse_args(argv)
    try:
        if args.bag:
            image, stamp = views_from_bag(args.bag, args.topic, args.index)
            source = f"{args.bag} {args.topic}[{args.index}]"
        else:
            from rvt_ros.ros.views_client import receive_views  # lazy: rclpy only for a live topic: --bag works without ROS

            image, stamp, _ = receive_views(args.topic, args.timeout)
            source = args.topic
        views = unstack_views(image, num_views=len(VIEWS))
    except (TimeoutError, ValueError, FileNotFoundError) as e:
        print(f"rvt-ros views: {e}", file=sys.stderr)
        return 1
    path = write_png(views, args.out, title=f"{source} @ {stamp:.3f} s")
    print(f"wrote {path} ({views.shape[-1]} px views, stamp {stamp:.3f} s)")
    return 0
