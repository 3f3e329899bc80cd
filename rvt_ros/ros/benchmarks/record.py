"""`rvt-ros bench record`: message loss and throughput of recorder_node, and what compression buys.

    rvt-ros bench record [--duration 60] [--scenarios sim4 rgbd30] [--compression storage] [--out DIR]

Scenarios (the targets of the recording issue):
  sim4    4 cameras (front, left_shoulder, right_shoulder, wrist; 128x128 RGB-D) at 10 Hz, each frame
          with its camera_info and pose, plus /joint_states at 100 Hz;
  rgbd30  one 640x480 RGB-D camera at 30 Hz (a real camera's rate).
Each scenario: a source bag of sim-rendered frames (a few distinct frame sets cycled) is written
in-process, `rvt-ros play` publishes it in real time into a fresh graph (its own ROS domain), a
recorder_node process records it, and every topic's recorded count is compared with the source.
Then the same messages are written in-process in each compression mode (size, write speed).
Rows are printed as tables and written to DIR/record.json, the bags under DIR/record/. No rclpy here:
the ROS side runs in child processes.
"""
from __future__ import annotations

import os
import shutil
import signal
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from rvt_ros.core import franka, topics
from rvt_ros.data import messages as M
from rvt_ros.data.bag import BagWriter, open_reader
from rvt_ros.report import BenchConfig, parse_bench, print_table, write_json
from rvt_ros.ros.env import claim_domain_id, node_env
from rvt_ros.sim.camera import camera_specs
from rvt_ros.sim.world import World

CAMERAS4 = ("front", "left_shoulder", "right_shoulder", "wrist")


def render_frame_sets(cameras, width: int, height: int, n: int = 6) -> list[dict]:
    """n distinct frame sets of the stack_blocks scene with the arm at different poses."""
    world = World("stack_blocks", 0, 0)
    specs = camera_specs(list(cameras), width, height)
    out = []
    try:
        for k in range(n):
            q = np.asarray(franka.Q_READY) + 0.15 * np.sin(np.arange(7) + k)
            world.arm.submit(list(franka.ARM_JOINTS), [0.6], [q], now_s=world.time_s)
            world.step(240)
            out.append(world.frames(specs))
    finally:
        world.close()
    return out


def write_source(path: Path, scenario: str, duration_s: float) -> dict[str, int]:
    """The source bag of a scenario; returns per-topic message counts."""
    if scenario == "sim4":
        cams, w, h, cam_hz, js_hz = CAMERAS4, 128, 128, 10.0, 100.0
    elif scenario == "rgbd30":
        cams, w, h, cam_hz, js_hz = ("front",), 640, 480, 30.0, 0.0
    else:
        raise ValueError(f"unknown scenario {scenario!r}")
    sets = render_frame_sets(cams, w, h)

    names = list(franka.ARM_JOINTS) + list(franka.FINGER_JOINTS)
    events = []
    for i in range(int(duration_s * cam_hz)):
        events.append((int(round(1e9 * (1.0 + i / cam_hz))), "frames", i))
    for i in range(int(duration_s * js_hz)):
        events.append((int(round(1e9 * (1.0 + i / js_hz))), "joints", i))
    events.sort()
    with BagWriter(path, "storage") as bag:
        M.add_standard_topics(bag, cams)
        M.write_json(bag, topics.EPISODE, {"task": "bench", "variation": 0, "seed": 0, "description": "bench",
                                           "bodies": [], "success": False, "start_stamp": 1.0, "stamp": 1.0}, int(1e9) - 1)
        for t_ns, kind, i in events:
            if kind == "frames":
                frames = sets[i % len(sets)]
                M.write_frames(bag, frames, t_ns)
            else:
                q = np.sin(np.arange(9) + i * 0.01)
                bag.write_msg(topics.JOINT_STATES, t_ns, M.joint_state(t_ns, names, q, np.cos(q), np.zeros(9)))
        counts = {t: i.count for t, i in bag.topics.items() if i.count}
    return counts


def _cpu_s(pid: int) -> float:
    try:
        fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
        return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")
    except (OSError, IndexError, ValueError):
        return float("nan")


def run_scenario(out: Path, scenario: str, duration_s: float, compression: str) -> dict:
    src = out / f"src_{scenario}"
    rec_dir = out / f"rec_{scenario}"
    for p in (src, rec_dir):
        if p.exists():
            shutil.rmtree(p)
    source = write_source(src, scenario, duration_s)
    domain, lock = claim_domain_id()
    env = node_env(domain)
    py = sys.executable
    log_rec = open(out / f"recorder_{scenario}.log", "w")
    rec = subprocess.Popen([py, "-m", "rvt_ros.ros.nodes.recorder_node", "--ros-args", "-p", f"out_dir:={rec_dir}",
                            "-p", f"compression:={compression}", "-p", "topics:=[/joint_states,/cameras/*/color/image_raw,/cameras/*/depth/image_raw]"],
                           env=env, stdout=log_rec, stderr=subprocess.STDOUT, start_new_session=True)
    try:
        play = subprocess.run([py, "-m", "rvt_ros.ros.player", str(src), "--wait-subscribers", "30", "--linger", "2"],
                              env=env, capture_output=True, text=True, timeout=duration_s * 3 + 120)
        time.sleep(2.0)
        cpu = _cpu_s(rec.pid)
    finally:
        if rec.poll() is None:
            os.killpg(rec.pid, signal.SIGINT)
            try:
                rec.wait(60)
            except subprocess.TimeoutExpired:
                os.killpg(rec.pid, signal.SIGKILL)
        log_rec.close()
        lock.close()
    bags = sorted(p for p in rec_dir.iterdir() if p.is_dir()) if rec_dir.exists() else []
    recorded: dict[str, int] = {}
    size = 0
    for b in bags:
        with open_reader(b) as r:
            for c in r.connections:
                recorded[c.topic] = recorded.get(c.topic, 0) + c.msgcount
        size += sum(f.stat().st_size for f in b.iterdir() if f.is_file())
    lost = sum(max(0, n - recorded.get(t, 0)) for t, n in source.items())
    raw_bytes = sum(f.stat().st_size for f in src.glob("*.mcap"))
    return {
        "scenario": scenario,
        "duration_s": duration_s,
        "topics": len(source),
        "published": sum(source.values()),
        "recorded": sum(min(n, recorded.get(t, 0)) for t, n in source.items()),
        "lost": lost,
        "bags": len(bags),
        "bag_mb": round(size / 1e6, 2),
        "mb_per_s": round(size / 1e6 / duration_s, 2),
        "recorder_cpu_pct": round(100 * cpu / (duration_s + 2.0), 1),
        "player_rc": play.returncode,
        "source_mb": round(raw_bytes / 1e6, 2),
    }, source, src


def compression_rows(src: Path, scenario: str) -> list[dict]:
    """Re-write the source bag's messages in each compression mode: size and write throughput."""
    with open_reader(src) as r:
        msgs = [(c.topic, c.msgtype, t, bytes(raw)) for c, t, raw in r.messages()]
        latched = {c.topic for c in r.connections if c.ext.offered_qos_profiles and c.ext.offered_qos_profiles[0].durability.name == "TRANSIENT_LOCAL"}
    raw = sum(len(m[3]) for m in msgs)
    rows = []
    tmp = Path(tempfile.mkdtemp(prefix="rvt_bench_bag_"))
    try:
        for mode in ("none", "storage", "message", "file"):
            path = tmp / mode
            t0 = time.perf_counter()
            with BagWriter(path, mode) as bag:
                for topic, msgtype, t, data in msgs:
                    if not bag.has_topic(topic):
                        bag.add_topic(topic, msgtype, latched=topic in latched)
                    bag.write(topic, t, data)
            dt = time.perf_counter() - t0
            size = sum(f.stat().st_size for f in path.iterdir() if f.is_file())
            rows.append({"scenario": scenario, "compression": mode, "mb": round(size / 1e6, 2), "ratio": round(raw / size, 2),
                         "write_mb_per_s": round(raw / 1e6 / dt, 1)})
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    return rows


@dataclass
class RecordBenchConfig(BenchConfig):
    duration: float = field(default=60.0, metadata={"help": "seconds of data per scenario"})
    scenarios: list = field(default_factory=lambda: ["sim4", "rgbd30"], metadata={"choices": ["sim4", "rgbd30"], "help": "scenarios"})
    compression: str = field(default="storage", metadata={"choices": ["none", "storage", "message", "file"], "help": "bag compression"})


def main(argv: list[str] | None = None) -> int:
    args = parse_bench(RecordBenchConfig, argv, "record", __doc__.split("\n\n")[0])
    out = Path(args.out) / "record"  # the bags
    out.mkdir(parents=True, exist_ok=True)
    rows, comp = [], []
    for scenario in args.scenarios:
        row, _, src = run_scenario(out, scenario, args.duration, args.compression)
        rows.append(row)
        comp += compression_rows(src, scenario)
    print_table(f"recorder_node message loss ({args.compression} compression)", rows)
    print_table("compression (same messages, written in-process)", comp)
    path = write_json(args.result_path("record"), "record", rows, compression=comp)
    print(f"wrote {path}")
    return 1 if any(r["lost"] for r in rows) else 0


if __name__ == "__main__":
    sys.exit(main())
