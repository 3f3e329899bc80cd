"""`make demo` / `rvt-ros demo`: launch the simulated graph, capture one frame set from every camera
and write a contact sheet of the RGB and depth images (plus summary.json) under --out.

The ROS side is a plain client: it waits for the cameras, calls /cameras/capture and keeps the
images whose stamp is the one the capture answered, so the sheet shows one consistent frame set.
"""
from __future__ import annotations

import argparse
import json
import os
import threading
import time
from pathlib import Path

import numpy as np

from rvt_ros.launcher import Launcher
from rvt_ros.rosenv import node_env

CAMERAS = ("front", "left_shoulder", "right_shoulder", "wrist")


class FrameSetClient:
    """Collects color + depth images per camera, keyed by stamp (ns)."""

    def __init__(self, node, cameras):
        from sensor_msgs.msg import Image

        from rvt_ros.nodes.common import RELIABLE_SHALLOW

        self.frames: dict[int, dict] = {}
        self.lock = threading.Lock()
        for name in cameras:
            for kind in ("color", "depth"):
                node.create_subscription(
                    Image, f"/cameras/{name}/{kind}/image_raw",
                    lambda m, n=name, k=kind: self._on_image(n, k, m), RELIABLE_SHALLOW,
                )

    def _on_image(self, camera: str, kind: str, msg) -> None:
        from rvt_ros.nodes.common import image_to_numpy

        key = msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec
        with self.lock:
            self.frames.setdefault(key, {})[(camera, kind)] = image_to_numpy(msg)

    def frame_set(self, stamp_ns: int, cameras) -> dict | None:
        with self.lock:
            got = self.frames.get(stamp_ns, {})
            if all((c, k) in got for c in cameras for k in ("color", "depth")):
                return dict(got)
        return None


def contact_sheet(frames: dict, cameras, path: Path, title: str) -> None:
    """2 x len(cameras) grid: RGB on top, depth (metres, NaN grey) below."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(2, len(cameras), figsize=(3.2 * len(cameras), 6.4), squeeze=False)
    cmap = matplotlib.colormaps["viridis"].copy()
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
    plt.close(fig)


def capture_frame_set(domain_id: int, cameras, timeout_s: float) -> tuple[int, dict, dict]:
    """Wait for the graph, trigger /cameras/capture, return (stamp ns, frames, episode dict)."""
    import rclpy
    from rclpy.executors import MultiThreadedExecutor
    from std_msgs.msg import String
    from std_srvs.srv import Trigger

    from rvt_ros.nodes.common import LATCHED

    os.environ.update(node_env(domain_id))
    context = rclpy.Context()
    rclpy.init(context=context)
    node = rclpy.create_node("rvt_demo", context=context)
    executor = MultiThreadedExecutor(num_threads=2, context=context)
    executor.add_node(node)
    spinner = threading.Thread(target=executor.spin, daemon=True)
    spinner.start()
    try:
        episode: dict = {}
        node.create_subscription(String, "/sim/episode", lambda m: episode.update(json.loads(m.data)), LATCHED)
        client = FrameSetClient(node, cameras)
        capture = node.create_client(Trigger, "/cameras/capture")
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            if episode and capture.service_is_ready():
                answer = capture.call(Trigger.Request(), timeout_sec=10.0)  # noqa: F841 - blocking call
                if answer is not None and answer.success:
                    stamp_ns = int(round(float(answer.message) * 1e9))
                    while time.monotonic() < deadline:
                        frames = client.frame_set(stamp_ns, cameras)
                        if frames is not None:
                            return stamp_ns, frames, episode
                        time.sleep(0.05)
            time.sleep(0.2)
        raise TimeoutError(f"no complete frame set from {list(cameras)} within {timeout_s:.0f} s")
    finally:
        executor.shutdown()
        node.destroy_node()
        rclpy.shutdown(context=context)


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(prog="rvt-ros demo", description=__doc__)
    parser.add_argument("--out", default="demo_output", help="output folder")
    parser.add_argument("--task", default="stack_blocks")
    parser.add_argument("--variation", type=int, default=0)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--timeout", type=float, default=120.0, help="seconds to wait for the frame set")
    args = parser.parse_args(argv)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    overrides = [f"sim_node.task:={args.task}", f"sim_node.variation:={args.variation}", f"sim_node.seed:={args.seed}"]
    with Launcher("sim_cameras", overrides, output="log") as launch:
        print(f"demo: graph on ROS_DOMAIN_ID={launch.domain_id}, logs in {launch.log_dir}")
        try:
            stamp_ns, frames, episode = capture_frame_set(launch.domain_id, CAMERAS, args.timeout)
        except TimeoutError as e:
            print(f"demo: FAILED: {e}")
            return 1
    sheet = out / "frame_set.png"
    title = f"{episode.get('task')} v{episode.get('variation')} seed {episode.get('seed')}: \"{episode.get('description')}\" at t={stamp_ns * 1e-9:.3f} s"
    contact_sheet(frames, CAMERAS, sheet, title)
    summary = {
        "stamp": stamp_ns * 1e-9,
        "episode": episode,
        "cameras": {
            c: {"valid_depth_fraction": float(np.isfinite(frames[(c, "depth")]).mean()),
                "shape": list(frames[(c, "color")].shape)} for c in CAMERAS
        },
        "contact_sheet": str(sheet),
    }
    (out / "summary.json").write_text(json.dumps(summary, indent=2))
    print(f"demo: wrote {sheet} and {out / 'summary.json'}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
