"""Language grounding in closed loop: did each episode move the part its command names?

    python benchmarks/grounding.py checkpoints/rvt_suite_cpu/eval/eval.json [--out grounding.json]

Reads the props' final joints that `rvt-ros eval` keeps per episode (`object_joints`), for the
tasks whose variations name one of several identical parts:
- open_drawer, put_item_in_drawer: the drawer open most at the end, if open by at least the
  task's CLOSED_M (3 cm), against the drawer the variation names;
- turn_tap: the tap turned most at the end, if by at least the task's IDLE_DEG (20 deg), and the
  way it turned, against the variation's tap and direction.
Prints, per task, what was asked against what moved (a confusion table, successes in brackets),
and writes the same numbers as JSON.
"""
from __future__ import annotations

import argparse
import json
from collections import defaultdict

import numpy as np

from rvt_ros.sim.tasks import cabinet, open_drawer, turn_tap

def drawer_moved(variation: int, joints: dict) -> tuple[str, str]:
    """-> (the drawer asked for, the drawer open most if open CLOSED_M or more, else "none")."""
    openings = [joints.get(f"cabinet/drawer_{d}", 0.0) for d in cabinet.DRAWERS]
    k = int(np.argmax(openings))
    return cabinet.DRAWERS[variation], (cabinet.DRAWERS[k] if openings[k] >= open_drawer.CLOSED_M else "none")


def tap_moved(variation: int, joints: dict) -> tuple[str, str]:
    """-> (the tap and way asked for, the tap turned most and its way if by IDLE_DEG or more, else "none")."""
    asked = f"{turn_tap.SIDES[variation // 2]} {turn_tap.DIRECTIONS[variation % 2]}"
    angles_deg = {s: np.degrees(joints.get(f"tap/{s}", 0.0)) for s in turn_tap.SIDES}
    side = max(angles_deg, key=lambda s: abs(angles_deg[s]))
    if abs(angles_deg[side]) < turn_tap.IDLE_DEG:
        return asked, "none"
    return asked, f"{side} {'anticlockwise' if angles_deg[side] > 0 else 'clockwise'}"


CLASSIFIERS = {"open_drawer": drawer_moved, "put_item_in_drawer": drawer_moved, "turn_tap": tap_moved}
PARTS = {"open_drawer": cabinet.DRAWERS, "put_item_in_drawer": cabinet.DRAWERS,
         "turn_tap": tuple(f"{s} {d}" for s in turn_tap.SIDES for d in turn_tap.DIRECTIONS)}


def main(argv=None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("eval_json", help="an eval.json written by rvt-ros eval")
    ap.add_argument("--out", default=None, help="JSON file")
    args = ap.parse_args(argv)

    episodes = json.load(open(args.eval_json))["episodes"]
    # task -> asked -> moved -> [episodes, successes]
    counts: dict = defaultdict(lambda: defaultdict(lambda: defaultdict(lambda: [0, 0])))
    for e in episodes:
        classify = CLASSIFIERS.get(e["task"])
        if classify is None or e.get("object_joints") is None:
            continue
        asked, moved = classify(int(e["variation"]), e["object_joints"])
        cell = counts[e["task"]][asked][moved]
        cell[0] += 1
        cell[1] += bool(e["success"])
    if not counts:
        raise SystemExit(f"{args.eval_json}: no episode of {sorted(CLASSIFIERS)} with object_joints")
    result = {"eval_json": args.eval_json, "tasks": {}}
    for task in sorted(counts):
        moved_columns = list(PARTS[task]) + ["none"]
        print(f"\n{task}: episodes (successes) by what was asked (rows) and what moved (columns)")
        print("| asked | " + " | ".join(moved_columns) + " |")
        print("|---" * (len(moved_columns) + 1) + "|")
        for asked in PARTS[task]:
            row = counts[task][asked]
            print(f"| {asked} | " + " | ".join(f"{row[m][0]} ({row[m][1]})" for m in moved_columns) + " |")
        table = {a: {m: {"episodes": n, "successes": k} for m, (n, k) in row.items()} for a, row in counts[task].items()}
        named = sum(row[a][0] for a, row in counts[task].items())
        total = sum(n for row in counts[task].values() for n, _ in row.values())
        result["tasks"][task] = {"asked_moved": table, "moved_the_asked_part": named, "episodes": total}
        print(f"moved the asked part in {named} of {total} episodes")
    if args.out:
        with open(args.out, "w") as f:
            json.dump(result, f, indent=1)
        print(f"wrote {args.out}")
    return result


if __name__ == "__main__":
    main()
