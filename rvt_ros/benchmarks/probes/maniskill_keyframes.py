"""How many keyframes the heuristic finds in ManiSkill planner demonstrations (teleoperation bags of
rvt_ros.learning.maniskill_demos), against the waypoints of the planner's own motion.

    python -m rvt_ros.benchmarks.probes.maniskill_keyframes --data bags/maniskill [--per-task 20] [--out keyframes.json]

Per bag: the keyframes rvt_ros.data.dataset finds (the samples training gets) and the waypoints of
the planner's motion for the same (task, seed) (rvt_ros.sim.maniskill_planner.PlannedMotion.waypoints,
recomputed in a ManiSkill process). Per task it prints the mean of each and how often the counts
agree; it writes the rows as JSON.
"""
from __future__ import annotations

import argparse
from collections import defaultdict
from pathlib import Path

import numpy as np
from tqdm import tqdm

from rvt_ros.data.dataset import DatasetConfig, load_samples
from rvt_ros.data.recording import parse_episode_name
from rvt_ros.report import print_table, write_json
from rvt_ros.sim.maniskill_process import ManiSkillProcess


def main(argv=None) -> list[dict]:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", required=True, help="the folder of task folders of bags")
    ap.add_argument("--per-task", type=int, default=20, help="bags per task (the first ones by seed)")
    ap.add_argument("--out", default=None, help="JSON file")
    args = ap.parse_args(argv)
    bags = defaultdict(list)
    for path in sorted(Path(args.data).glob("*/*_v0_s*")):
        parsed = parse_episode_name(path.name)
        if parsed is not None:
            bags[parsed[0]].append((parsed[2], path))
    rows = []
    world = None
    try:
        for task, found in sorted(bags.items()):
            found = sorted(found)[: args.per_task]
            if world is None:
                world = ManiSkillProcess(task, found[0][0], cameras=("front",), width=16, height=16)
            heuristic, planner = [], []
            for seed, path in tqdm(found, desc=task, unit="bag"):
                samples = load_samples(path, DatasetConfig())
                waypoints = world.planned_motion(task, seed).waypoints()
                heuristic.append(len(samples))
                planner.append(len(waypoints))
            rows.append({"task": task, "bags": len(found), "heuristic_keyframes": round(float(np.mean(heuristic)), 2),
                         "planner_waypoints": round(float(np.mean(planner)), 2),
                         "equal_count": round(float(np.mean(np.array(heuristic) == np.array(planner))), 2),
                         "more_than_waypoints": round(float(np.mean(np.array(heuristic) > np.array(planner))), 2)})
    finally:
        if world is not None:
            world.close()
    print_table("heuristic keyframes against the planner's waypoints", rows)
    if args.out:
        write_json(args.out, "maniskill_keyframes", rows)
    return rows


if __name__ == "__main__":
    main()
