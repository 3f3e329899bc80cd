"""`rvt-ros bench render`: fusion + RVT re-rendering speed and memory.

The work (issue 3): fuse 4 x 128x128 RGB-D frames (65,536 pixels) of the sim's stack_blocks scene,
rendered by the sim's own cameras (TinyRenderer, pybullet DIRECT), and render the 5 virtual views
at 220x220. Also renders a worst case: 65,536 random points all inside the cube.

Timings are medians over --repeats runs after warm-up, wall clock, on the torch threads given.
Memory (untimed): one fuse + render in a fresh process (a warm process reuses freed blocks, so its
RSS never moves): peak RSS above the RSS just before, sampled by a thread from /proc/self/statm
(torch releases the GIL in its ops), and tracemalloc's peak of Python/numpy allocations.
Targets: render <= 10 ms, fusion + render <= 20 ms (median).

    rvt-ros bench render [--out DIR] [--repeats 30] [--threads 1,2] [--device cpu]
"""
from __future__ import annotations

import gc
import multiprocessing as mp
import os
import statistics
import threading
import time
import tracemalloc
from dataclasses import dataclass, field

import numpy as np
import pybullet as pb
import torch

from rvt_ros import report
from rvt_ros.core.workspace import Workspace
from rvt_ros.perception.fusion import CameraFrame, fuse
from rvt_ros.perception.render import OrthoRenderer
from rvt_ros.report import BenchConfig, parse_bench
from rvt_ros.sim.camera import CAMERA_NAMES, camera_specs, render_frames
from rvt_ros.sim.world import build_scene

TARGET_RENDER_MS = 10.0
TARGET_TOTAL_MS = 20.0
_PAGE = os.sysconf("SC_PAGE_SIZE")


def sim_frames(size: int = 128, task: str = "stack_blocks") -> list[CameraFrame]:
    """The 4 default sim cameras on a freshly built scene (variation 0, seed 0)."""

    client = pb.connect(pb.DIRECT)
    try:
        scene = build_scene(client, task, 0, 0)
        frames = render_frames(scene, camera_specs(CAMERA_NAMES, size, size), stamp_s=0.0)
    finally:
        pb.disconnect(client)
    return [CameraFrame(f.name, f.stamp_s, f.rgb, f.depth, f.K, f.pose) for f in frames.values()]


def _rss() -> int:
    with open("/proc/self/statm") as f:
        return int(f.read().split()[1]) * _PAGE


class _PeakRSS:
    """Samples RSS in a thread while the block runs; .extra_mb = peak - RSS at entry."""

    def __enter__(self):
        gc.collect()
        self.base = _rss()
        self.peak = self.base
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._sample, daemon=True)
        self._thread.start()
        return self

    def _sample(self):
        while not self._stop.is_set():
            self.peak = max(self.peak, _rss())
            time.sleep(0.0002)

    def __exit__(self, *exc):
        self._stop.set()
        self._thread.join()
        self.peak = max(self.peak, _rss())
        self.extra_mb = (self.peak - self.base) / 2**20


def _memory_child(frames, image_size, splat, threads, device, queue):
    torch.set_num_threads(threads)
    ws = Workspace.sim_table()
    dev = torch.device(device)
    OrthoRenderer(ws, image_size=8).render(torch.zeros(4, 3, device=dev), torch.zeros(4, 3, device=dev))  # load kernels
    r = OrthoRenderer(ws, image_size=image_size, splat_radius_px=splat)
    with _PeakRSS() as mem:
        tracemalloc.start()
        c = fuse(frames, ws)
        views = r.render(torch.from_numpy(c.points).to(dev), torch.from_numpy(c.colors).to(dev))
        _sync(dev)
        _, py_peak = tracemalloc.get_traced_memory()
        tracemalloc.stop()
    del views
    queue.put((mem.extra_mb, py_peak / 2**20))


def _memory_in_fresh_process(frames, image_size, splat, threads, device) -> tuple[float, float]:
    """(peak RSS above the start, MB; tracemalloc peak, MB) of one fuse + render in a fresh process:
    in a warm process freed blocks are reused and the RSS never moves."""
    ctx = mp.get_context("spawn")
    queue = ctx.Queue()
    proc = ctx.Process(target=_memory_child, args=(frames, image_size, splat, threads, device, queue))
    proc.start()
    try:
        return queue.get(timeout=120)
    finally:
        proc.join(10)


def _sync(device: torch.device) -> None:
    if device.type == "cuda":
        torch.cuda.synchronize(device)


def _time(fn, repeats: int, device) -> list[float]:
    for _ in range(3):
        fn()
    _sync(device)
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        _sync(device)
        times.append((time.perf_counter() - t0) * 1e3)
    return times


def _row(case: str, threads: int, device, times: list[float], target: float | None, **extra) -> dict:
    med = statistics.median(times)
    return {
        "case": case,
        "device": str(device),
        "threads": threads,
        "median_ms": round(med, 2),
        "p90_ms": round(float(np.percentile(times, 90)), 2),
        "min_ms": round(min(times), 2),
        "target_ms": target if target is not None else "",
        "meets": ("yes" if med <= target else "NO") if target is not None else "",
        "points": extra.pop("points", ""),
        "peak_extra_rss_mb": extra.pop("peak_extra_rss_mb", ""),
        "tracemalloc_peak_mb": extra.pop("tracemalloc_peak_mb", ""),
        **extra,
    }


def run(repeats: int = 30, threads_list=(1, 2), device: str = "cpu", image_size: int = 220) -> tuple[list[dict], dict]:
    ws = Workspace.sim_table()
    frames = sim_frames()
    pixels = sum(f.depth.size for f in frames)
    cloud = fuse(frames, ws)
    dev = torch.device(device)
    g = torch.Generator().manual_seed(0)
    random_points = (torch.rand(pixels, 3, generator=g) * ws.size + torch.tensor(ws.lower, dtype=torch.float32)).to(dev)
    random_colors = torch.rand(pixels, 3, generator=g).to(dev)
    info = {"pixels": pixels, "points_in_workspace": len(cloud), "per_camera": cloud.per_camera, "image_size": image_size}
    rows = []
    saved_threads = torch.get_num_threads()
    for threads in threads_list:
        torch.set_num_threads(threads)
        for splat in (0, 1):
            r = OrthoRenderer(ws, image_size=image_size, splat_radius_px=splat)
            pts, cols = torch.from_numpy(cloud.points).to(dev), torch.from_numpy(cloud.colors).to(dev)
            tag = f" splat {splat}" if splat else ""
            render_t = _time(lambda: r.render(pts, cols), repeats, dev)

            def total():
                c = fuse(frames, ws)
                return r.render(torch.from_numpy(c.points).to(dev), torch.from_numpy(c.colors).to(dev))

            total_t = _time(total, repeats, dev)
            extra_mb, py_peak_mb = _memory_in_fresh_process(frames, image_size, splat, threads, device)
            worst_t = _time(lambda: r.render(random_points, random_colors), repeats, dev)
            if splat == 0:
                fuse_t = _time(lambda: fuse(frames, ws), repeats, dev)
                rows.append(_row("fuse 4x128x128", threads, dev, fuse_t, None, points=len(cloud)))
            rows.append(_row(f"render 5x{image_size}{tag}", threads, dev, render_t, TARGET_RENDER_MS, points=len(cloud)))
            rows.append(
                _row(f"fuse + render{tag}", threads, dev, total_t, TARGET_TOTAL_MS, points=len(cloud),
                     peak_extra_rss_mb=round(extra_mb, 1), tracemalloc_peak_mb=round(py_peak_mb, 1))
            )
            rows.append(_row(f"render 5x{image_size}{tag}, {pixels} random pts in cube", threads, dev, worst_t, TARGET_RENDER_MS, points=pixels))
    torch.set_num_threads(saved_threads)
    return rows, info


@dataclass
class RenderBenchConfig(BenchConfig):
    repeats: int = field(default=30, metadata={"help": "timed repeats per row"})
    threads: str = field(default="1,2", metadata={"help": "comma-separated torch thread counts"})
    device: str = field(default="auto", metadata={"help": "cpu | cuda | auto (cuda when there is one)"})
    image_size: int = field(default=220, metadata={"help": "virtual view size, px"})


def main(argv: list[str] | None = None) -> int:
    args = parse_bench(RenderBenchConfig, argv, "render", "fusion + RVT virtual-view rendering benchmark")
    threads = [int(t) for t in args.threads.split(",") if t]
    device = ("cuda" if torch.cuda.is_available() else "cpu") if args.device == "auto" else args.device
    rows, info = run(args.repeats, threads, device, args.image_size)
    load = os.getloadavg()
    report.print_table(f"fusion + rendering ({info['points_in_workspace']} of {info['pixels']} pixels inside the cube; load {load[0]:.1f})", rows)
    path = report.write_json(args.result_path("render"), "render", rows, **info, load_avg=load, targets_ms={"render": TARGET_RENDER_MS, "fuse_render": TARGET_TOTAL_MS})
    print(f"wrote {path}")
    return 0
