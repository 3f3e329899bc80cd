"""Has the policy fitted its first decisions? It predicts the first keyframe (or --step's) of its own demonstrations.

    python -m rvt_ros.benchmarks.probes.first_decision_probe --checkpoint checkpoints/rvt_suite_cpu \
        --data /tmp/rvt_data/bags/slide_block_to_target_* --cache-dir /tmp/rvt_data/cache [--bags-per-task 100] [--step 0]

For `bags-per-task` demonstrations per task, the agent predicts from the observation of step
--step (0, the default: where only the command and the scene decide), and the keyframe is compared
with the demonstration's: position error (mm), the share within NEAR_MM, and the yaw error modulo
180 deg. Demonstrations shorter than that are left out.
For a slide_block_to_target decision whose demonstrated keyframe lies at the run-up point (the
expert's, for the asked target, within RUN_UP_MM in x and y: above it, or down behind the block),
it also asks which run-up point, the asked target's or the other one's, the prediction is nearer.
Why: a first decision that is wrong on the training demonstrations is a fitting problem, not one
of new scenes (docs/experiments/E018).
--data takes bag folders as well as single bags; name only the tasks wanted, since every bag named
is read.
"""
from __future__ import annotations

import argparse
from collections import defaultdict

import numpy as np

from rvt_ros.benchmarks.probes import probe_data
from rvt_ros.benchmarks.probes.grounding import Scenes, run_up_xy
from rvt_ros.benchmarks.probes.rotation_probe import gripper_yaw_gap_deg, yaw_deg
from rvt_ros.report import write_result

NEAR_MM = 20.0
RUN_UP_MM = 10.0


def main(argv=None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    probe_data.add_arguments(ap, bags_per_task=100)
    ap.add_argument("--step", type=int, default=0, help="the decision probed: 0 = the first")
    args = ap.parse_args(argv)

    agent, ds, bags_of = probe_data.load(args)
    scenes = Scenes()
    rows = defaultdict(list)  # task -> [(position_error_mm, yaw_error_deg, nearer_asked_run_up or None)]
    for task, bags in bags_of.items():
        for b in bags:
            sample = next((s for s in ds.episode_samples(b) if s.step == args.step), None)
            if sample is None:
                continue
            action = agent.act(sample.points, sample.colors, sample.command, sample.proprio)
            error_mm = 1000 * float(np.linalg.norm(np.asarray(action.position) - np.asarray(sample.position)))
            yaw_error = gripper_yaw_gap_deg(yaw_deg(action.quaternion), yaw_deg(sample.quaternion))
            nearer = None
            if task == "slide_block_to_target":
                episode = ds.episodes[b]  # the bag's /sim/episode: the scene to rebuild
                _, state = scenes(task, int(episode["variation"]), int(episode["seed"]))
                xy, asked = np.asarray(action.position)[:2], run_up_xy(state, "target")
                if 1000 * np.linalg.norm(np.asarray(sample.position)[:2] - asked) <= RUN_UP_MM:
                    nearer = bool(np.linalg.norm(xy - asked) < np.linalg.norm(xy - run_up_xy(state, "distractor_target")))
            rows[task].append((error_mm, yaw_error, nearer))

    result = {"checkpoint": args.checkpoint, "step": args.step, "near_mm": NEAR_MM, "tasks": {}}
    print(f"| task | decisions at step {args.step} | position error median (mm) | within {NEAR_MM:.0f} mm | yaw error median (deg) | nearer the asked run-up |")
    print("|---|---|---|---|---|---|")
    for task in sorted(rows):
        error_mm, yaw_error, nearer = zip(*rows[task])
        error_mm, nearer = np.array(error_mm), [n for n in nearer if n is not None]
        r = result["tasks"][task] = {
            "samples": len(error_mm), "position_error_median_mm": float(np.median(error_mm)),
            "within_share": float(np.mean(error_mm <= NEAR_MM)),
            "yaw_error_median_deg": float(np.median(yaw_error)),
            "nearer_asked_run_up": int(sum(nearer)) if nearer else None,
        }
        shown = "-" if r["nearer_asked_run_up"] is None else f"{r['nearer_asked_run_up']} of {len(nearer)}"
        print(f"| {task} | {r['samples']} | {r['position_error_median_mm']:.0f} | {100 * r['within_share']:.0f} % | "
              f"{r['yaw_error_median_deg']:.0f} | {shown} |")
    write_result(args.out, result)
    return result


if __name__ == "__main__":
    main()
