"""policy_node decision latency in a live graph: settled (or command) -> /rvt/action published.

    rvt-ros bench decision [--samples 6] [--profile policy_untrained] [--out bench_output] [NODE.PARAM:=VALUE ...]
    decision_latency(samples=6) -> list[dict]   (for `rvt-ros bench model`)

Starts the profile (sim_node + camera_node + fusion_node + executor_node + policy_node, untrained
cpu preset by default) with the Launcher, sends commands, and reads `decision_latency_s` from
/rvt/status at each action: the wall time from the moment the policy began waiting (the
executor's settled status, or the command for step 0) to the action published. It includes the
capture request, rendering the cameras, fusion, the virtual views, transport, inference and
decoding. The untrained model's random actions often fail in the executor; the loop then ends
and the next command starts a new one, so every sample is a real wait-decide-publish cycle.
"""
from __future__ import annotations

import statistics
import time
from dataclasses import dataclass, field

from rvt_ros.report import BenchConfig, parse_bench, print_table, write_json
from rvt_ros.ros.driver import PolicyGraph
from rvt_ros.ros.launcher import Launcher
from rvt_ros.ros.tools import ros_client

STATUS_DEPTH = 200


def decision_latency(samples: int = 6, profile: str = "policy_untrained", overrides=(), timeout_s: float = 300.0,
                     command: str = "stack 2 red blocks") -> list[dict]:
    """-> one row per action: {"step", "kind" ("after settled" | "after command"), "latency_ms",
    "episode_end" (the state and reason that ended its episode, on the episode's last row)}."""
    rows: list[dict] = []
    with Launcher(profile, overrides=overrides, output="log") as launch, launch.joined(), ros_client("bench_decision") as (node, executor):
        graph = PolicyGraph(node, executor, history=STATUS_DEPTH)
        deadline = time.monotonic() + timeout_s
        graph.wait_ready(timeout_s)
        seen_actions: set[str] = set()
        while len(rows) < samples:
            mark = graph.send(command)
            end = graph.follow(mark, max(0.0, deadline - time.monotonic()))
            if end is None:
                raise TimeoutError(f"bench decision: timed out (logs in {launch.log_dir})")
            for s in graph.statuses_since(mark):
                if s["state"] == "executing" and s["action_id"] not in seen_actions and s["decision_latency_s"] is not None:
                    seen_actions.add(s["action_id"])
                    rows.append({"step": s["step"], "kind": "after settled" if s["step"] > 0 else "after command",
                                 "latency_ms": round(s["decision_latency_s"] * 1e3, 1)})
            if rows:
                rows[-1]["episode_end"] = f"{end['state']}: {end['reason'][:60]}"
            time.sleep(1.0)  # let the arm come to rest before the next command
    for r in rows:
        r.setdefault("episode_end", "")
    return rows[:samples]


@dataclass
class DecisionBenchConfig(BenchConfig):
    samples: int = field(default=6, metadata={"help": "decisions to time"})
    profile: str = field(default="policy_untrained", metadata={"help": "launch profile of the graph"})
    overrides: list = field(default_factory=list, metadata={"positional": True, "metavar": "NODE.PARAM:=VALUE",
                                                            "help": "parameter overrides of the profile"})


def main(argv=None) -> int:
    a = parse_bench(DecisionBenchConfig, argv, "decision", __doc__.split("\n\n")[0])
    rows = decision_latency(a.samples, a.profile, a.overrides)
    lat = [r["latency_ms"] for r in rows]
    print_table("policy_node decision latency (settled/command -> /rvt/action), wall ms", rows)
    print(f"median {statistics.median(lat):.0f} ms, min {min(lat):.0f} ms, max {max(lat):.0f} ms over {len(lat)} actions")
    print(f"wrote {write_json(a.result_path('decision'), 'decision', rows, median_ms=statistics.median(lat))}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
