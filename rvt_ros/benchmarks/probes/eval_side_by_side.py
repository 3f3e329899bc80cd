"""Success per task of several `rvt-ros eval` runs side by side: a markdown table and a grouped bar chart.

    python -m rvt_ros.benchmarks.probes.eval_side_by_side "shipped, canonical=eval/a" "shipped, held-out=eval/b" \
        [...] --out side_by_side.png

Each argument is LABEL=FOLDER (a folder with eval.json). The runs should share their scenes; the
table says how many episodes each task had in each run.
"""
from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np
from matplotlib.figure import Figure


def read_runs(specs: list[str]) -> dict[str, dict[str, tuple[int, int]]]:
    """["LABEL=FOLDER", ...] -> {label: {task: (successes, episodes)}} from each folder's eval.json episodes."""
    runs = {}
    for spec in specs:
        label, _, folder = spec.rpartition("=")
        if not label:
            raise ValueError(f"want LABEL=FOLDER, got {spec!r}")
        episodes = json.loads((Path(folder) / "eval.json").read_text())["episodes"]
        counts: dict[str, list[int]] = {}
        for e in episodes:
            c = counts.setdefault(e["task"], [0, 0])
            c[0] += int(bool(e["success"]))
            c[1] += 1
        runs[label] = {t: (s, n) for t, (s, n) in counts.items()}
    return runs


def markdown(runs: dict) -> str:
    labels = list(runs)
    tasks = list(next(iter(runs.values())))
    lines = ["| task | " + " | ".join(labels) + " |", "|---|" + "---|" * len(labels)]
    for t in tasks:
        lines.append(f"| {t} | " + " | ".join(f"{runs[k][t][0]}/{runs[k][t][1]}" if t in runs[k] else "-" for k in labels) + " |")
    totals = [(sum(s for s, _ in runs[k].values()), sum(n for _, n in runs[k].values())) for k in labels]
    lines.append("| **all** | " + " | ".join(f"**{s}/{n} ({100 * s / n:.0f} %)**" for s, n in totals) + " |")
    return "\n".join(lines)


def plot(runs: dict, path) -> Path:
    labels = list(runs)
    tasks = list(next(iter(runs.values())))
    fig = Figure(figsize=(11, 4))
    ax = fig.subplots()
    width = 0.8 / len(labels)
    for k, label in enumerate(labels):
        rates = [runs[label][t][0] / runs[label][t][1] if t in runs[label] else 0 for t in tasks]
        ax.bar(np.arange(len(tasks)) + (k - (len(labels) - 1) / 2) * width, rates, width, label=label)
    ax.set_xticks(np.arange(len(tasks)), [t.replace("_", "\n") for t in tasks], fontsize=8)
    ax.set_ylabel("success")
    ax.set_ylim(0, 1.05)
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    return Path(path)


def main(argv=None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("runs", nargs="+", help="LABEL=FOLDER")
    ap.add_argument("--out", default="side_by_side.png")
    args = ap.parse_args(argv)
    runs = read_runs(args.runs)
    print(markdown(runs))
    print(f"wrote {plot(runs, args.out)}")
    return runs


if __name__ == "__main__":
    main()
