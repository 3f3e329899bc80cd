"""The `rvt-ros` command. Each subcommand lives in the module that owns the concept; this file only
dispatches (imports are lazy, so `rvt-ros say` does not load torch)."""
from __future__ import annotations

import importlib
import signal
import sys

from rvt_ros.core.memory import keep_freed_memory

#: command -> ("module:function", help). The function takes argv (list of str) and returns an exit code.
COMMANDS: dict[str, tuple[str, str]] = {
    "launch": ("rvt_ros.ros.launcher.cli:main", "start the nodes of a profile (shipped name or YAML path)"),
    "say": ("rvt_ros.ros.tools:say", "publish a language command on /rvt/command"),
    "topics": ("rvt_ros.ros.tools:topics", "list topics and their types"),
    "echo": ("rvt_ros.ros.tools:echo", "print messages of a topic (images summarized)"),
    "param": ("rvt_ros.ros.tools:param", "set a node parameter: NODE NAME VALUE"),
    "reset": ("rvt_ros.ros.tools:reset", "reset the sim (/sim/reset)"),
    "diag": ("rvt_ros.ros.tools:diag", "the latest /diagnostics status of every node"),
    "lifecycle": ("rvt_ros.ros.tools:lifecycle", "read or change a managed node's lifecycle state: NODE [get|configure|activate|...]"),
    "demo": ("rvt_ros.ros.demo.run:main", "run the main job and write pictures under demo_output/"),
    "calibrate": ("rvt_ros.perception.calibration:main", "solve a hand-eye calibration from stations (fixed or wrist camera)"),
    "views": ("rvt_ros.ros.views_tool:main", "write a PNG of the 5 virtual views (live topic or bag)"),
    "record": ("rvt_ros.ros.nodes.recorder_node:record", "record topics into rosbag2 MCAP bags, one per episode"),
    "bag info": ("rvt_ros.data.bag_tools:info", "topics, counts, duration and episode metadata of bags"),
    "bag repair": ("rvt_ros.data.bag_tools:repair", "repair a bag whose recorder was killed"),
    "play": ("rvt_ros.ros.player:main", "replay a bag into a graph, with /clock"),
    "generate": ("rvt_ros.learning.generate:main", "record expert demonstrations in one process"),
    "train": ("rvt_ros.learning.train.cli:main", "train RVT from bags"),
    "eval": ("rvt_ros.ros.eval_client:main", "closed-loop success per task"),
    "eval grounding": ("rvt_ros.learning.evaluate.grounding:main", "how often the command check refuses what it should, and only that"),
    "bench sim": ("rvt_ros.ros.benchmarks.sim:main", "benchmark physics, cameras and the sim node graph"),
    "bench record": ("rvt_ros.ros.benchmarks.record:main", "benchmark recorder message loss and compression"),
    "bench render": ("rvt_ros.benchmarks.render:main", "benchmark fusion + rendering"),
    "bench control": ("rvt_ros.ros.benchmarks.control:main", "benchmark IK, planning and executor latency"),
    "bench model": ("rvt_ros.benchmarks.model:main", "benchmark the MVT presets: size, memory, forward latency"),
    "bench decision": ("rvt_ros.ros.benchmarks.decision:main", "policy_node decision latency, settled to action published"),
    "bench train": ("rvt_ros.benchmarks.train:main", "training samples/s, rendering and augmentation included"),
    "bench experts": ("rvt_ros.learning.experts:main", "scripted expert and replay-baseline success per task"),
}


def _usage() -> str:
    width = max(len(c) for c in COMMANDS)
    lines = ["usage: rvt-ros COMMAND [ARGS...]", "", "commands:"]
    lines += [f"  {c.ljust(width)}  {h}" for c, (_, h) in COMMANDS.items()]
    return "\n".join(lines)


_stopped_by: list[int] = []


def _interrupt(signum, frame) -> None:
    """SIGINT and SIGTERM end a tool the same way, as KeyboardInterrupt, so its cleanup runs."""
    _stopped_by.append(signum)
    raise KeyboardInterrupt


def main(argv: list[str] | None = None) -> int:
    """Dispatch to the command's function. A command stopped by SIGINT or SIGTERM exits quietly:
    0 when that is its normal end (record, echo, play, launch handle it themselves), else 128 + the
    signal's number (130 for Ctrl-C, 143 for SIGTERM)."""
    argv = list(sys.argv[1:] if argv is None else argv)
    if not argv or argv[0] in ("-h", "--help"):
        print(_usage())
        return 0
    for words in (2, 1):
        name = " ".join(argv[:words])
        if len(argv) >= words and name in COMMANDS:
            target = COMMANDS[name][0]
            module, function = target.split(":")
            for sig in (signal.SIGINT, signal.SIGTERM):
                signal.signal(sig, _interrupt)
            keep_freed_memory()
            try:
                return int(getattr(importlib.import_module(module), function)(argv[words:]) or 0)
            except KeyboardInterrupt:
                return 128 + (_stopped_by[-1] if _stopped_by else signal.SIGINT)
    print(f"rvt-ros: unknown command {' '.join(argv[:2])!r}\n\n{_usage()}", file=sys.stderr)
    return 2


if __name__ == "__main__":
    sys.exit(main())
