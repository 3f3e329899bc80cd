"""The tables of an evaluation: success per task with its std, failures by kind, the Markdown table,
the bar chart, and the agreement of in-process and ROS episodes."""
from __future__ import annotations

import textwrap
from pathlib import Path

import numpy as np
from matplotlib.figure import Figure
from scipy.spatial.transform import Rotation

from rvt_ros.episode.loop import failure_kind
from rvt_ros.learning.evaluate.config import EvalConfig


def group_rates(records: list[dict], config: EvalConfig) -> list[float]:
    """Success rates of the std's groups: the repeats (R > 1), else `groups` consecutive seed groups."""
    if not records:
        return []
    if config.repeats > 1:
        return [float(np.mean([r["success"] for r in records if r["repeat"] == k])) for k in range(config.repeats)]
    ordered = sorted(records, key=lambda r: r["seed"])
    g = max(1, min(int(config.groups), len(ordered)))
    return [float(np.mean([r["success"] for r in part])) for part in np.array_split(np.array(ordered, dtype=object), g)]


def task_rows(records: list[dict], baselines: dict | None, config: EvalConfig) -> list[dict]:
    rows = []
    per_group = []
    for task in config.tasks:
        mine = [r for r in records if r["task"] == task]
        rates = group_rates(mine, config)
        per_group.append(rates)
        row = {"task": task, "episodes": len(mine), "success": float(np.mean([r["success"] for r in mine])) if mine else None,
               "std": float(np.std(rates)) if rates else None, "mean_steps": float(np.mean([r["steps"] for r in mine])) if mine else None}
        if baselines is not None:
            for name in ("expert", "replay"):
                vals = [baselines[(r["task"], r["variation"], r["seed"])][name] for r in mine if (r["task"], r["variation"], r["seed"]) in baselines]
                row[name] = float(np.mean(vals)) if vals else None
                grouped = group_rates([{**r, "success": baselines[(r["task"], r["variation"], r["seed"])][name]} for r in mine
                                       if (r["task"], r["variation"], r["seed"]) in baselines], config)
                row[f"{name}_std"] = float(np.std(grouped)) if grouped else None
        rows.append(row)
    if rows and all(r["success"] is not None for r in rows):
        n = min(len(p) for p in per_group)
        overall = [float(np.mean([p[k] for p in per_group])) for k in range(n)]
        mean = {"task": "mean", "episodes": sum(r["episodes"] for r in rows), "success": float(np.mean([r["success"] for r in rows])),
                "std": float(np.std(overall)) if overall else None, "mean_steps": float(np.mean([r["mean_steps"] for r in rows]))}
        if baselines is not None:
            for name in ("expert", "replay"):
                vals = [r[name] for r in rows if r.get(name) is not None]
                mean[name] = float(np.mean(vals)) if vals else None
                stds = [r[f"{name}_std"] for r in rows if r.get(f"{name}_std") is not None]
                mean[f"{name}_std"] = float(np.mean(stds)) if stds else None
        rows.append(mean)
    return rows


def failure_rows(records: list[dict]) -> list[dict]:
    """The failed episodes grouped by the kind of their end reason (episode.failure_kind), most
    frequent first: [{"reason", "episodes", "tasks": {task: count}}]."""
    groups: dict[str, dict[str, int]] = {}
    for r in records:
        if not r["success"]:
            tasks = groups.setdefault(failure_kind(r["reason"] or ""), {})
            tasks[r["task"]] = tasks.get(r["task"], 0) + 1
    rows = [{"reason": k, "episodes": sum(t.values()), "tasks": dict(sorted(t.items(), key=lambda kv: -kv[1]))} for k, t in groups.items()]
    return sorted(rows, key=lambda r: -r["episodes"])


def markdown(rows: list[dict], title: str, std_over: str, failures: list[dict] = ()) -> str:
    has_base = any("expert" in r for r in rows)
    head = "| task | episodes | policy success | " + ("expert | replay baseline | " if has_base else "") + "mean keyframes |"
    lines = [f"## {title}", "", f"success as mean ± std over {std_over}", "", head, "|" + "---|" * (head.count("|") - 1)]
    pct = lambda m, s: "-" if m is None else f"{100 * m:.0f}% ± {100 * (s or 0):.0f}"  # noqa: E731
    for r in rows:
        cells = [r["task"] if r["task"] != "mean" else "**mean**", str(r["episodes"]), pct(r["success"], r["std"])]
        if has_base:
            cells += [pct(r.get("expert"), r.get("expert_std")), pct(r.get("replay"), r.get("replay_std"))]
        cells.append("-" if r["mean_steps"] is None else f"{r['mean_steps']:.1f}")
        lines.append("| " + " | ".join(cells) + " |")
    if failures:
        lines += ["", "why the failed episodes ended", "", "| reason | episodes | tasks |", "|---|---|---|"]
        for f in failures:
            tasks = ", ".join(f"{t} {n}" for t, n in f["tasks"].items())
            lines.append(f"| {f['reason'].replace('|', '/')} | {f['episodes']} | {tasks} |")
    return "\n".join(lines) + "\n"


def bar_chart(rows: list[dict], path: Path, title: str) -> Path:
    names = [r["task"] for r in rows]
    series = [("policy", "success", "std", "tab:blue")]
    if any("expert" in r for r in rows):
        series += [("scripted expert", "expert", "expert_std", "tab:green"), ("replay baseline", "replay", "replay_std", "tab:gray")]
    x = np.arange(len(names))
    w = 0.8 / len(series)
    fig = Figure(figsize=(max(6, 1.2 * len(names) + 2), 4))
    ax = fig.subplots()
    for k, (label, key, std, color) in enumerate(series):
        vals = [100 * (r.get(key) or 0) for r in rows]
        errs = [100 * (r.get(std) or 0) for r in rows]
        ax.bar(x + (k - (len(series) - 1) / 2) * w, vals, w, yerr=errs, capsize=2, label=label, color=color)
    ax.set_xticks(x)
    ax.set_xticklabels(names, rotation=30, ha="right")
    ax.set_ylim(0, 105)
    ax.set_ylabel("success (%)")

    ax.set_title("\n".join(textwrap.wrap(title, 70)), fontsize=9)
    ax.legend(loc="upper right", fontsize=8)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=90)
    return path


def agreement(a: list[dict], b: list[dict]) -> dict:
    """How far the first actions of the same scenes are apart in two lists of records, and how often the outcomes agree."""
    by = {(r["task"], r["variation"], r["seed"]): r for r in b}
    rows = []
    for r in a:
        o = by.get((r["task"], r["variation"], r["seed"]))
        if o is None or not r["first_action"] or not o["first_action"]:
            continue
        fa, fb = r["first_action"], o["first_action"]
        dq = Rotation.from_quat(fa["quaternion"]).inv() * Rotation.from_quat(fb["quaternion"])
        rows.append({"task": r["task"], "seed": r["seed"],
                     "position_m": float(np.linalg.norm(np.subtract(fa["position"], fb["position"]))),
                     "rotation_deg": float(np.degrees(dq.magnitude())),
                     "gripper_same": fa["gripper_open"] == fb["gripper_open"],
                     "collision_same": fa["ignore_collisions"] == fb["ignore_collisions"],
                     "outcome_same": r["success"] == o["success"]})
    return {
        "episodes": rows,
        "max_position_m": max((x["position_m"] for x in rows), default=None),
        "max_rotation_deg": max((x["rotation_deg"] for x in rows), default=None),
        "first_action_flags_agree": float(np.mean([x["gripper_same"] and x["collision_same"] for x in rows])) if rows else None,
        "outcome_agreement": float(np.mean([x["outcome_same"] for x in rows])) if rows else None,
    }
