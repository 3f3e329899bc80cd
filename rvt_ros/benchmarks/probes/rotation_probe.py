"""Does the policy read an orientation from the scene, or keep the one its gripper already has?

    python -m rvt_ros.benchmarks.probes.rotation_probe --checkpoint checkpoints/rvt_suite_cpu --data /tmp/rvt_data/bags \
        --cache-dir /tmp/rvt_data/cache [--bags-per-task 6] [--out rotation.json]

For every keyframe sample of `bags-per-task` demonstrations per task (spread over the bags in name
order), the agent predicts from the sample's observation, and its yaw (extrinsic z Euler angle) is
compared with the demonstration's, modulo 180 degrees (a parallel gripper's symmetry). Samples fall
in three groups:
- "step 0": the first decision, where the gripper still stands at its start pose;
- "kept": later decisions whose demonstrated yaw is within CHANGE_DEG of the keyframe before it,
  which is where the gripper stands when the observation is taken;
- "changed": later decisions that turn the gripper by more than CHANGE_DEG.
A sample after a recovery demonstration's perturbed keyframe (no sample itself) is left out: the
yaw it turned from is not known.
A model that reads the scene is as good on "changed" as on "kept". One that keeps its gripper's
yaw is right on "kept" and, on "changed", stays near the previous keyframe's yaw ("to_previous").

Prints per task and group: samples, the median error (deg), the share within CHANGE_DEG, and the
median distance to the previous keyframe's yaw; writes the same numbers as JSON.
"""
from __future__ import annotations

import argparse
from collections import defaultdict

import numpy as np

from rvt_ros.benchmarks.probes import probe_data
from rvt_ros.policy.rotation import quat_to_euler_deg
from rvt_ros.report import write_result

CHANGE_DEG = 10.0  # a demonstrated turn larger than this from the keyframe before counts as a change
GROUPS = ("step 0", "kept", "changed")


def yaw_deg(quaternion_xyzw) -> float:
    return float(quat_to_euler_deg(np.asarray(quaternion_xyzw, dtype=float)[None])[0, 2])


def gripper_yaw_gap_deg(a_deg: float, b_deg: float) -> float:
    """|a - b| modulo 180 degrees, in [0, 90]: a parallel gripper looks the same turned by 180."""
    d = (a_deg - b_deg) % 180.0
    return float(min(d, 180.0 - d))


def group_of(step: int, want_deg: float, previous_deg: float | None) -> str | None:
    """The sample's group; None when the keyframe before it is no sample (a recovery
    demonstration's perturbed one), so the yaw it turned from is unknown."""
    if step == 0:
        return "step 0"
    if previous_deg is None:
        return None
    return "kept" if gripper_yaw_gap_deg(want_deg, previous_deg) <= CHANGE_DEG else "changed"


def summary(rows: list[tuple[float, float]]) -> dict:
    """rows: (error_deg, to_previous_deg or nan) -> the group's numbers."""
    error = np.array([e for e, _ in rows])
    to_previous = np.array([p for _, p in rows if not np.isnan(p)])
    return {"samples": len(rows), "error_median_deg": float(np.median(error)),
            "within_share": float(np.mean(error <= CHANGE_DEG)),
            "to_previous_median_deg": float(np.median(to_previous)) if len(to_previous) else None}


def main(argv=None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    probe_data.add_arguments(ap, bags_per_task=6)
    args = ap.parse_args(argv)

    agent, ds, bags_of = probe_data.load(args)
    rows = defaultdict(list)  # (task, group) -> [(error_deg, to_previous_deg)]
    for task, bags in bags_of.items():
        for b in bags:
            samples = ds.episode_samples(b)
            demonstrated = {s.step: yaw_deg(s.quaternion) for s in samples}
            for s in samples:
                want, previous = demonstrated[s.step], demonstrated.get(s.step - 1)
                group = group_of(s.step, want, previous)
                if group is None:
                    continue
                predicted = yaw_deg(agent.act(s.points, s.colors, s.command, s.proprio).quaternion)
                to_previous = float("nan") if previous is None else gripper_yaw_gap_deg(predicted, previous)
                rows[(task, group)].append((gripper_yaw_gap_deg(predicted, want), to_previous))

    result = {"checkpoint": args.checkpoint, "change_deg": CHANGE_DEG, "tasks": defaultdict(dict)}
    print(f"| task | group | samples | error median (deg) | within {CHANGE_DEG:.0f} deg | to the previous keyframe's yaw (deg) |")
    print("|---|---|---|---|---|---|")
    for task in sorted(bags_of):
        for group in GROUPS:
            if rows[(task, group)]:
                r = result["tasks"][task][group] = summary(rows[(task, group)])
                to_previous = "-" if r["to_previous_median_deg"] is None else f"{r['to_previous_median_deg']:.0f}"
                print(f"| {task} | {group} | {r['samples']} | {r['error_median_deg']:.0f} | "
                      f"{100 * r['within_share']:.0f} % | {to_previous} |")
    result["tasks"] = dict(result["tasks"])
    write_result(args.out, result)
    return result


if __name__ == "__main__":
    main()
