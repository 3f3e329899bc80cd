"""`rvt-ros bench decision`: how long the policy takes to act, through the launched graph, stage by stage.

    rvt-ros bench decision [--samples 12] [--checkpoint DIR] [--test-time-shifts K] [--untrained]
                           [--scenes turn_tap:1:100001 ...] [--out bench_output] [NODE.PARAM:=VALUE ...]
    rvt-ros bench decision [NODE.PARAM:=VALUE ...] --against NODE.PARAM:=VALUE ... [--rounds 3]

By default it measures what ships: the `sim_demo` graph (sim, cameras, fusion, policy, executor as
processes) with the shipped checkpoint and its inference settings (copies of the scene, precision),
on validation scenes the model solves. Each scene is reset, its command sent, and the episode
followed to its end; every decision's /rvt/status `timings` (policy_node's stages) and the
/cameras/status and /fusion/status of its frame set are read back. Two kinds of decision:
- "command -> first action": the wait starts when the command arrives;
- "settled -> next action": it starts at the executor's `succeeded` status of the previous action.
Stages (wall ms): `capture request` (from the wait's start to the /cameras/capture request whose
frame set was used: more than a fraction of a millisecond only when a frame set from before settling
was refused and another asked for), `camera state wait`, `camera render`, `camera publish` (the
camera node: request -> a state from after it, the cameras rendered, the images sent), `transport`
(the rest of the wait for the views: the request, the images and the views in transit; fusion takes
in the first images while the camera still sends the others, so when that overlap is the larger
the rest is negative and reads 0), `frame-set assembly`, `fuse`, `views render`, `fusion publish`
(fusion_node: its first image -> set complete, the cloud, the virtual views, /rvt/points and the
views sent), `views decode`, `text`, `shifted copies`, `model`, `combine + decode`, `publish`
(policy_node). The table gives the median and 90th percentile of each; the JSON keeps every
decision, and `decision.png` stacks the medians. The title names the precision, CPU kernels, torch
threads and scheduling policy_node reports on /rvt/status. `--cpu-isa avx2` runs the graph with its
kernels restricted to AVX2 (policy.precision.AVX2_KERNELS_ENV): an AVX2-only machine's kernel path,
fp32 under the shipped "auto" precision, on a machine that has more.

With `--against`, two settings are compared: A (the overrides before it) and B (A plus the ones
after it), each in `rounds` fresh graphs, alternating A B, B A, A B, ... so that a drift of the
machine's speed over minutes (tens of percent on a shared 2-core machine, docs/experiments E048)
favours neither. The table gives each round's median of each kind for A and B and B - A, then the
median of each over the rounds and in how many rounds B was faster; `decision_compare.json` keeps
every run's decisions, and `decision_compare.png` draws each run's median.
"""
from __future__ import annotations

import json
import os
import statistics
import time
from dataclasses import dataclass, field

import numpy as np
from matplotlib import colormaps
from matplotlib.figure import Figure
from std_msgs.msg import String
from tqdm import tqdm

from rvt_ros.core import topics
from rvt_ros.policy.precision import AVX2_KERNELS_ENV
from rvt_ros.report import BenchConfig, parse_bench, print_table, write_json
from rvt_ros.ros.driver import PolicyGraph
from rvt_ros.ros.launcher import Launcher
from rvt_ros.ros.nodes.episode import INFERENCE_FIELDS
from rvt_ros.ros.qos import latched
from rvt_ros.ros.tools import ros_client

STATUS_DEPTH = 200
#: (label, where it is read: "policy" /rvt/status timings (s), "camera" /cameras/status (ms), "fusion"
#: /fusion/status (ms), None: the rest of the wait for the views; the key)
STAGES = (("capture request", "policy", "capture_request_s"), ("camera state wait", "camera", "state_wait_ms"),
          ("camera render", "camera", "render_ms"), ("camera publish", "camera", "publish_ms"), ("transport", None, None),
          ("frame-set assembly", "fusion", "assembly_ms"), ("fuse", "fusion", "fuse_ms"), ("views render", "fusion", "render_ms"),
          ("fusion publish", "fusion", "publish_ms"), ("views decode", "policy", "views_decode_s"), ("text", "policy", "text_s"),
          ("shifted copies", "policy", "copies_s"), ("model", "policy", "model_s"), ("combine + decode", "policy", "decode_s"),
          ("publish", "policy", "publish_s"))
#: the stages inside policy_node's wait for the views; the wait less these is "transport"
IN_WAIT = ("capture request", "camera state wait", "camera render", "camera publish", "frame-set assembly", "fuse",
           "views render", "fusion publish")
KINDS = ("command -> first action", "settled -> next action")
#: --cpu-isa: what each choice adds to the launched graph's environment
CPU_ISA_ENV = {"native": {}, "avx2": AVX2_KERNELS_ENV}


@dataclass
class DecisionBenchConfig(BenchConfig):
    samples: int = field(default=12, metadata={"help": "decisions to time (over the scenes, in turn)"})
    checkpoint: str = field(default="", metadata={"help": "checkpoint folder (default: the shipped one)"})
    test_time_shifts: int = field(default=0, metadata={"help": "copies of the scene per decision (0: the checkpoint's)"})
    untrained: bool = field(default=False, metadata={"help": "a random cpu-preset model instead (one copy)"})
    scenes: list = field(default_factory=lambda: ["turn_tap:1:100001", "open_drawer:0:100000", "put_item_in_drawer:0:100000"],
                         metadata={"help": "TASK:VARIATION:SEED validation scenes, in turn"})
    profile: str = field(default="sim_demo", metadata={"help": "launch profile of the graph"})
    overrides: list = field(default_factory=list, metadata={"positional": True, "metavar": "NODE.PARAM:=VALUE",
                                                            "help": "parameter overrides of the profile (after the ones above)"})
    episode_timeout_s: float = field(default=600.0, metadata={"help": "wall s per episode"})
    against: list = field(default_factory=list, metadata={
        "metavar": "NODE.PARAM:=VALUE",
        "help": "a second setting to compare with: these overrides on top of the others (give those first)"})
    rounds: int = field(default=3, metadata={"help": "with --against: graphs of each setting, in alternating order"})
    cpu_isa: str = field(default="native", metadata={"choices": tuple(CPU_ISA_ENV),
                                                     "help": "CPU kernels of the graph: the machine's, or AVX2 only (an AVX2-only machine's path)"})


def graph_overrides(config: DecisionBenchConfig) -> list[str]:
    """The profile overrides that select the model: the shipped one (nothing to say), another, or none."""
    if config.untrained:
        return ["policy_node.checkpoint:=none", "policy_node.allow_untrained:=true", "fusion_node.checkpoint:=none", "fusion_node.image_size:=110"]
    out = [f"policy_node.checkpoint:={config.checkpoint}", f"fusion_node.checkpoint:={config.checkpoint}"] if config.checkpoint else []
    return out + ([f"policy_node.test_time_shifts:={config.test_time_shifts}"] if config.test_time_shifts else [])


def setting_overrides(config: DecisionBenchConfig, extra=()) -> list[str]:
    """All overrides of one graph: the model's (graph_overrides), the positional ones, then `extra`
    (the compared setting's)."""
    return graph_overrides(config) + list(config.overrides) + list(extra)


def graph_env(config: DecisionBenchConfig) -> dict:
    """The launched graph's environment: this process's, with the kernels held to AVX2 under --cpu-isa avx2."""
    return {**os.environ, **CPU_ISA_ENV[config.cpu_isa]}


def describe(inference: dict) -> str:
    """policy_node's precision, CPU kernels, torch threads and scheduling, as its /rvt/status gave them, in words."""
    rt = inference.get("realtime_priority")
    return (f"{inference.get('precision')}, {inference.get('cpu_capability')} kernels, {inference.get('torch_threads')} torch thread(s), "
            + (f"SCHED_FIFO {rt}" if rt else "normal scheduler"))


def stage_row(status: dict, fusion: dict | None, camera: dict | None = None) -> dict:
    """One decision's stages in ms, from its /rvt/status (timings) and its frame set's /fusion/status
    and /cameras/status; a stage none reports is None."""
    t = status.get("timings") or {}
    row = {"kind": KINDS[0] if status["step"] == 0 else KINDS[1], "step": status["step"],
           "total": 1e3 * status["decision_latency_s"] if status.get("decision_latency_s") is not None else None}
    for label, source, key in STAGES:
        if source == "policy":
            row[label] = 1e3 * t[key] if key in t else None
        elif source is not None:
            report = camera if source == "camera" else fusion
            row[label] = report.get(key) if report else None
    wait = 1e3 * t["wait_views_s"] if "wait_views_s" in t else None
    row["transport"] = None if wait is None else max(0.0, wait - sum(row[s] or 0.0 for s in IN_WAIT))
    return row


def frame_set_status(statuses: dict, stamp: float | None) -> dict | None:
    """Of `statuses` (frame-set stamp -> /fusion/status or /cameras/status), the one of the frame set
    stamped `stamp` (s; within 1 ms: the views' stamp went through a message header), or None."""
    if stamp is None or not statuses:
        return None
    near = min((k for k in statuses if k is not None), key=lambda k: abs(k - stamp), default=None)
    return statuses[near] if near is not None and abs(near - stamp) < 1e-3 else None


def summarize(rows: list[dict]) -> list[dict]:
    """Per kind: the median and the 90th percentile of every stage and of the total, ms."""
    out = []
    for kind in KINDS:
        mine = [r for r in rows if r["kind"] == kind]
        if not mine:
            continue
        for stat, fn in (("median", np.median), ("p90", lambda v: np.percentile(v, 90))):
            entry = {"kind": kind, "stat": stat, "n": len(mine)}
            for label in ["total", *(s for s, *_ in STAGES)]:
                values = [r[label] for r in mine if r.get(label) is not None]
                entry[label] = round(float(fn(values)), 1) if values else None
            out.append(entry)
    return out


def chart(summary: list[dict], path, title: str) -> None:
    """A stacked bar per kind of the median stages (ms)."""
    medians = [s for s in summary if s["stat"] == "median"]
    fig = Figure(figsize=(11, 4.5))
    ax = fig.subplots()
    for i, s in enumerate(medians):
        left = 0.0
        for j, (label, *_) in enumerate(STAGES):
            width = s.get(label) or 0.0
            ax.barh(i, width, left=left, color=colormaps["tab20"](j), label=label if i == 0 else None)  # 15 stages, 20 colours
            left += width
        ax.text(left, i, f"  {s['total']:.0f} ms total (median, {s['n']} decisions)", va="center", fontsize=8)
    ax.set_yticks(range(len(medians)), [s["kind"] for s in medians])
    ax.set_xlim(0, 1.45 * max((s["total"] or 0.0) for s in medians) + 1.0)
    ax.set_xlabel("wall ms (median of each stage)")
    ax.set_title(title, fontsize=9)
    ax.legend(fontsize=7, loc="upper left", bbox_to_anchor=(1.01, 1.0))
    fig.tight_layout()
    fig.savefig(path, dpi=120)


def run_medians(rows: list[dict]) -> dict[str, float | None]:
    """Per kind, the median total (ms) of one run's decisions (None: no decision of that kind)."""
    out = {}
    for kind in KINDS:
        totals = [r["total"] for r in rows if r["kind"] == kind and r["total"] is not None]
        out[kind] = statistics.median(totals) if totals else None
    return out


def compare_order(rounds: int) -> list[tuple[int, str]]:
    """(round, setting) in run order: A B, then B A, then A B, ..."""
    return [(r, s) for r in range(1, rounds + 1) for s in (("A", "B") if r % 2 else ("B", "A"))]


def compare_rounds(runs: list[dict]) -> list[dict]:
    """runs: [{"round", "setting": "A" | "B", "median_ms": {kind: ms}}] -> per kind, one row per round
    (A, B, B - A, ms) and a last one: the median of each over the rounds and in how many B was faster."""
    out = []
    for kind in KINDS:
        by_round: dict[int, dict[str, float | None]] = {}
        for run in runs:
            by_round.setdefault(run["round"], {})[run["setting"]] = run["median_ms"].get(kind)
        pairs = [(r, v.get("A"), v.get("B")) for r, v in sorted(by_round.items())]
        diffs = []
        for r, a, b in pairs:
            diff = None if a is None or b is None else b - a
            if diff is not None:
                diffs.append(diff)
            out.append({"kind": kind, "round": r, "A": _ms(a), "B": _ms(b), "B - A": _ms(diff), "B faster": None if diff is None else diff < 0})
        column = lambda i: [p[i] for p in pairs if p[i] is not None]  # noqa: E731
        out.append({"kind": kind, "round": "median", "A": _ms(statistics.median(column(1))) if column(1) else None,
                    "B": _ms(statistics.median(column(2))) if column(2) else None,
                    "B - A": _ms(statistics.median(diffs)) if diffs else None, "B faster": f"{sum(d < 0 for d in diffs)} of {len(diffs)}"})
    return out


def _ms(value: float | None) -> float | None:
    return None if value is None else round(float(value), 1)


def compare_chart(runs: list[dict], path, title: str) -> None:
    """Each run's median per kind, by round: A and B side by side (ms)."""
    fig = Figure(figsize=(10, 4.5))
    axes = fig.subplots(1, len(KINDS), squeeze=False)[0]
    for ax, kind in zip(axes, KINDS):
        for setting, colour in (("A", "tab:blue"), ("B", "tab:orange")):
            mine = [r for r in runs if r["setting"] == setting and r["median_ms"].get(kind) is not None]
            ax.plot([r["round"] for r in mine], [r["median_ms"][kind] for r in mine], "o-", color=colour, label=setting)
        ax.set_title(kind, fontsize=9)
        ax.set_xlabel("round")
        ax.set_ylabel("median wall ms of the run")
        ax.set_xticks(sorted({r["round"] for r in runs}))
        ax.set_ylim(0, 1.15 * max([r["median_ms"][kind] for r in runs if r["median_ms"].get(kind) is not None] or [1.0]))
        ax.legend(fontsize=8)
    fig.suptitle(title, fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=120)


def decision_stages(config: DecisionBenchConfig, inference: dict, log=print, extra: list[str] = ()) -> list[dict]:
    """Run the scenes in turn until config.samples decisions; -> one stage_row per decision.
    `inference` gets policy_node's precision, cpu_capability, torch_threads and realtime_priority from its /rvt/status;
    `extra`: overrides after config's own (the compared setting)."""
    rows: list[dict] = []
    scenes = [(t, int(v), int(s)) for t, v, s in (x.split(":") for x in config.scenes)]
    overrides = setting_overrides(config, extra)
    reports: dict[str, dict[float, dict]] = {topics.FUSION_STATUS: {}, topics.CAMERA_STATUS: {}}  # by frame-set stamp
    with Launcher(config.profile, overrides=overrides, output="log", env=graph_env(config)) as launch, launch.joined(), \
            ros_client("bench_decision") as (node, executor):
        graph = PolicyGraph(node, executor, history=STATUS_DEPTH)
        def on_report(msg, topic) -> None:
            status = json.loads(msg.data)
            reports[topic][status.get("frame_set_stamp")] = status
        for topic in reports:
            node.create_subscription(String, topic, lambda m, t=topic: on_report(m, t), latched(100))
        graph.wait_ready(300.0)
        inference.update({k: graph.last_status.get(k) for k in INFERENCE_FIELDS})
        log(f"bench decision: graph up ({launch.log_dir}); checkpoint {graph.last_status.get('checkpoint')}, {describe(inference)}")
        k = 0
        while len(rows) < config.samples:
            if k >= 3 * len(scenes):
                raise RuntimeError(f"bench decision: {len(rows)} decision(s) after {k} episodes (logs in {launch.log_dir})")
            task, variation, seed = scenes[k % len(scenes)]
            k += 1
            episode = graph.reset_scene(task, variation, seed)
            mark = graph.send(episode["description"])
            seen: set[str] = set()

            def collect() -> bool:
                for s in graph.statuses_since(mark):
                    if s["state"] == "executing" and s["action_id"] and s["action_id"] not in seen and s.get("timings"):
                        seen.add(s["action_id"])
                        stamp = s.get("observation_stamp")
                        rows.append(stage_row(s, frame_set_status(reports[topics.FUSION_STATUS], stamp),
                                              frame_set_status(reports[topics.CAMERA_STATUS], stamp)))
                if len(rows) >= config.samples:
                    graph.stop()
                    return True
                return False
            end = graph.follow(mark, config.episode_timeout_s, episode["description"], on_poll=collect)
            collect()
            how = "stopped: enough decisions" if len(rows) >= config.samples else (f"{end['state']}: {end['reason']}" if end else "timed out")
            log(f"  {task} v{variation} s{seed}: {len(seen)} decision(s), {how}")
            graph.spin_until(lambda: graph.last_status and graph.last_status["state"] not in ("executing", "deciding", "waiting_for_views"), 30.0)
            time.sleep(1.0)  # the arm at rest before the next scene
    return rows[: config.samples]


def compare(config: DecisionBenchConfig) -> int:
    """--against: A and B in alternating graphs, `rounds` each; the table, JSON and chart."""
    if config.rounds < 1:
        raise SystemExit(f"bench decision: --rounds {config.rounds}: at least 1")
    settings = {"A": [], "B": list(config.against)}
    runs = []
    for round_, setting in tqdm(compare_order(config.rounds), desc="bench decision: graphs", unit="graph"):
        inference: dict = {}
        rows = decision_stages(config, inference, log=tqdm.write, extra=settings[setting])
        runs.append({"round": round_, "setting": setting, "against": settings[setting], "inference": inference,
                     "median_ms": run_medians(rows), "decisions": rows})
        tqdm.write(f"  round {round_} {setting}: " + ", ".join(f"{k} {v:.0f} ms" for k, v in runs[-1]["median_ms"].items() if v is not None))
    described = {s: describe(next(r["inference"] for r in runs if r["setting"] == s)) for s in settings}
    title = (f"policy decision through the {config.profile} graph\nA: {describe_overrides(config)} ({described['A']})\n"
             f"B: {describe_overrides(config, config.against)} ({described['B']})")
    table = compare_rounds(runs)
    print_table(title.replace("\n", ", ") + "; median of each run, wall ms", table)
    path = config.result_path("decision_compare")
    write_json(path, "decision_compare", table, runs=runs, overrides=setting_overrides(config),
               against=list(config.against), scenes=config.scenes, cpu_isa=config.cpu_isa)
    compare_chart(runs, path.with_suffix(".png"), title)
    print(f"wrote {path} and {path.with_suffix('.png')}")
    return 0


def describe_overrides(config: DecisionBenchConfig, extra=()) -> str:
    """A setting's overrides of the profile, in words."""
    return " ".join(setting_overrides(config, extra)) or "the profile as it ships"


def main(argv=None) -> int:
    config = parse_bench(DecisionBenchConfig, argv, "decision", __doc__.split("\n\n")[0])
    if config.against:
        return compare(config)
    inference: dict = {}
    rows = decision_stages(config, inference)
    summary = summarize(rows)
    what = "untrained cpu preset" if config.untrained else (config.checkpoint or "the shipped checkpoint")
    shifts = 1 if config.untrained else (config.test_time_shifts or "the checkpoint's")
    title = f"policy decision through the {config.profile} graph: {what}, shifted copies {shifts}, {describe(inference)}"
    print_table(f"{title}; wall ms", summary)
    path = write_json(config.result_path("decision"), "decision", summary, decisions=rows, median_ms=run_medians(rows), **inference,
                      overrides=setting_overrides(config), scenes=config.scenes, cpu_isa=config.cpu_isa)
    chart(summary, config.result_path("decision").with_suffix(".png"), title)
    print(f"wrote {path} and {config.result_path('decision').with_suffix('.png')}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
