"""`rvt-ros bench sim`: physics and camera speed in-process, and sim_node + camera_node as processes.

Rows: in-process physics steps/s; TinyRenderer ms per camera per size; the node graph's real-time
factor (sim seconds per wall second), state message rate, and camera frame-set rate and lag
(sim time at receipt minus the frame's stamp).
"""
from __future__ import annotations

import sys
import threading
import time
from dataclasses import dataclass, field

import numpy as np
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import Image, JointState

from rvt_ros.core import franka, topics
from rvt_ros.core.workspace import Workspace
from rvt_ros.perception import depth_to_points
from rvt_ros.report import BenchConfig, parse_bench, print_table, write_json
from rvt_ros.ros.common import stamp_to_sec
from rvt_ros.ros.launcher import Launcher
from rvt_ros.ros.qos import RELIABLE, RELIABLE_SHALLOW
from rvt_ros.ros.tools import ros_client
from rvt_ros.sim.camera import CAMERA_NAMES, camera_specs, render_frames
from rvt_ros.sim.world import PHYSICS_HZ, World


def bench_physics(seconds: float) -> list[dict]:
    w = World()
    w.arm.submit(franka.ARM_JOINTS, [2.0], [franka.Q_READY + 0.3], now_s=w.time_s)
    n, t0 = 0, time.perf_counter()
    while time.perf_counter() - t0 < seconds:
        w.step(PHYSICS_HZ // 10)
        w.snapshot()
        n += PHYSICS_HZ // 10
    dt = time.perf_counter() - t0
    w.close()
    return [{"what": "physics step + snapshot (in-process)", "value": n / dt, "unit": "steps/s",
             "note": f"{n / dt / PHYSICS_HZ:.1f}x real time"}]


def bench_render(repeats: int) -> list[dict]:
    w = World()
    rows = []
    for size in (128, 256):
        for name in CAMERA_NAMES:
            specs = camera_specs([name], size, size)
            render_frames(w.scene, specs, 0.0)
            t0 = time.perf_counter()
            for _ in range(repeats):
                render_frames(w.scene, specs, 0.0)
            rows.append({"what": f"render {name} {size}x{size}", "value": (time.perf_counter() - t0) / repeats * 1e3,
                         "unit": "ms", "note": "TinyRenderer, one core"})
    w.close()
    return rows


def bench_coverage() -> list[dict]:
    """How well the default rig sees Workspace.sim_table(): per camera, the fraction of pixels whose
    point lies in the cube and of the cube's table area (40x40 grid) it sees unoccluded; and the union."""
    ws = Workspace.sim_table()
    w = World()
    gx, gy = np.meshgrid(np.linspace(ws.lower[0], ws.upper[0], 40), np.linspace(ws.lower[1], ws.upper[1], 40))
    grid = np.c_[gx.ravel(), gy.ravel(), np.zeros(gx.size)]
    union = np.zeros(len(grid), bool)
    rows = []
    for name in CAMERA_NAMES:
        f = render_frames(w.scene, camera_specs([name]), 0.0)[name]
        in_cube = ws.contains(depth_to_points(f.depth, f.K, f.pose).reshape(-1, 3)).mean()
        inv = np.linalg.inv(f.pose)
        pc = grid @ inv[:3, :3].T + inv[:3, 3]
        with np.errstate(divide="ignore", invalid="ignore"):
            uv = pc[:, :2] / pc[:, 2:] * [f.K[0, 0], f.K[1, 1]] + [f.K[0, 2], f.K[1, 2]]
        c, r = np.round(uv[:, 0]).astype(int), np.round(uv[:, 1]).astype(int)
        h, wd = f.depth.shape
        ok = (pc[:, 2] > 0) & (c >= 0) & (c < wd) & (r >= 0) & (r < h)
        seen = np.zeros(len(grid), bool)
        seen[ok] = np.abs(f.depth[r[ok], c[ok]] - pc[ok, 2]) < 0.01
        if name != "wrist":
            union |= seen
        rows.append({"what": f"{name}: pixels in the workspace cube", "value": float(in_cube), "unit": "fraction",
                     "note": f"sees {seen.mean():.2f} of the cube's table area"})
    rows.append({"what": "fixed cameras together", "value": float(union.mean()), "unit": "fraction",
                 "note": "of the cube's table area seen (props hide the rest)"})
    w.close()
    return rows


def bench_nodes(seconds: float) -> list[dict]:

    graph = {"nodes": [{"name": "sim_node"}, {"name": "camera_node"}]}  # the nodes' default parameters
    lk = threading.Lock()
    clock = {"sim": None}
    js_wall: list[float] = []
    frames: dict[str, list] = {}

    def on_clock(m):
        with lk:
            clock["sim"] = stamp_to_sec(m.clock)

    def on_js(m):
        with lk:
            js_wall.append(time.monotonic())

    def on_image(name, m):
        with lk:
            if clock["sim"] is not None:
                frames.setdefault(name, []).append((time.monotonic(), clock["sim"] - stamp_to_sec(m.header.stamp)))

    with Launcher(graph, output="log") as launch, launch.joined(), ros_client("bench_sim") as (node, ex):
        node.create_subscription(Clock, topics.CLOCK, on_clock, RELIABLE)
        node.create_subscription(JointState, topics.JOINT_STATES, on_js, RELIABLE)
        for cam in ("front", "left_shoulder", "right_shoulder", "wrist"):
            node.create_subscription(Image, topics.camera_topic(cam, "color"), lambda m, c=cam: on_image(c, m), RELIABLE_SHALLOW)
        threading.Thread(target=ex.spin, daemon=True).start()
        deadline = time.monotonic() + 120
        while time.monotonic() < deadline and len(frames.get("wrist", [])) < 3:
            time.sleep(0.1)
        if len(frames.get("wrist", [])) < 3:
            raise RuntimeError(f"sim_node / camera_node sent no frames in 120 s; logs in {launch.log_dir}")
        with lk:
            sim0, wall0, n_js0 = clock["sim"], time.monotonic(), len(js_wall)
            n_fr0 = {k: len(v) for k, v in frames.items()}
        time.sleep(seconds)
        with lk:
            sim1, wall1, n_js1 = clock["sim"], time.monotonic(), len(js_wall)
            lags = {k: [lag for _, lag in v[n_fr0.get(k, 0):]] for k, v in frames.items()}
    wall = wall1 - wall0
    rows = [
        {"what": "sim_node real-time factor", "value": (sim1 - sim0) / wall, "unit": "sim s / wall s", "note": "<= 1 by design"},
        {"what": "/joint_states rate", "value": (n_js1 - n_js0) / wall, "unit": "Hz (wall)", "note": "120 Hz in sim time"},
    ]
    for k, v in sorted(lags.items()):
        rows.append({"what": f"camera {k} frames", "value": len(v) / wall, "unit": "Hz (wall)",
                     "note": f"lag {np.median(v) * 1e3:.0f} ms sim (median)" if v else "none"})
    return rows


@dataclass
class SimBenchConfig(BenchConfig):
    seconds: float = field(default=5.0, metadata={"help": "measuring time per part, s"})
    no_nodes: bool = field(default=False, metadata={"help": "skip the node-process part"})


def main(argv=None) -> int:
    a = parse_bench(SimBenchConfig, argv, "sim", __doc__.split("\n\n")[0])
    rows = bench_physics(a.seconds) + bench_render(10) + bench_coverage()
    if not a.no_nodes:
        rows += bench_nodes(a.seconds)
    print_table("sim and cameras", rows)
    print(f"wrote {write_json(a.result_path('sim'), 'sim', rows)}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
