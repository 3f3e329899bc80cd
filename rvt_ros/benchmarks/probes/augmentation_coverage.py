"""Where SE(3) augmentation puts a training set's targets and its table, relative to the workspace cube.

    python -m rvt_ros.benchmarks.probes.augmentation_coverage --data /tmp/rvt_data/bags --cache-dir /tmp/rvt_data/cache \
        [--config cpu|paper|FILE.yaml] [--repeats 3] [--table-z-m 0.0] [--out coverage.json]

The renderer crops the cloud to the cube, so a translation that moves the table top below the
cube's bottom face removes the table from every view. At test time the scene is never moved and
the table is always in view. Per task, over `repeats` draws per keyframe with the training's own
`augment` (seeded), this prints the share of augmented samples:
- whose table top left the cube;
- whose target lies on the cube's lowest voxel row;
- whose translation had to be clipped to keep the target inside;
- made while holding a grasp (held), and of those the share whose canonicalized label is the
  held pose turned 180 degrees about the tool axis (rvt_ros.data.augmentation.held_label: with
  follow_held_yaw false such a label asks the wrist to turn the held object the other way).
It writes the same numbers as JSON.
"""
from __future__ import annotations

import argparse
from collections import defaultdict

import numpy as np

from rvt_ros.data.augmentation import augment, held_label, rotate_quaternion
from rvt_ros.learning.train import TrainConfig, held_orientations, load_data
from rvt_ros.policy.rotation import geodesic_deg
from rvt_ros.report import write_result


def main(argv=None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", nargs="+", required=True, help="bag files or folders")
    ap.add_argument("--cache-dir", default=None)
    ap.add_argument("--config", default="cpu", help="cpu | paper | a training YAML")
    ap.add_argument("--repeats", type=int, default=3, help="augmentation draws per keyframe")
    ap.add_argument("--table-z-m", type=float, default=0.0, help="table top height in panda_link0, m")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--out", default=None, help="JSON file")
    args = ap.parse_args(argv)

    config = TrainConfig.load(args.config)
    workspace = config.workspace
    voxel_m = workspace.size / config.model_config.image_size
    ds, tasks, _, _ = load_data(args.data, config, args.cache_dir, log=lambda *a, **k: None, keep_bags=8)
    rng = np.random.default_rng(args.seed)
    # samples, table cropped, target on the bottom row, clipped, held, held and flipped by canonicalizing
    counts = defaultdict(lambda: np.zeros(6))
    for i, task in enumerate(tasks):
        s = ds[i]
        held = held_orientations(ds, i)
        for _ in range(args.repeats):
            a = augment(np.zeros((1, 3)), s.position, s.quaternion, workspace, rng, config.augmentation_config)
            flipped = bool(held) and geodesic_deg(held_label(held, s.quaternion, a.yaw_deg), rotate_quaternion(s.quaternion, a.yaw_deg)) > 90
            row = [1, args.table_z_m + a.translation_m[2] < workspace.lower[2],
                   a.position[2] < workspace.lower[2] + voxel_m, a.clipped, bool(held), flipped]
            counts[task] += row
            counts["all"] += row
    result = {"config": args.config, "workspace": workspace.to_dict(), "voxel_m": voxel_m, "repeats": args.repeats,
              "augmentation": config.augmentation_config.to_dict(), "tasks": {}}
    print("| task | augmented samples | table cropped | target on the bottom voxel row | clipped | held | held, flipped by canonicalizing |\n"
          "|---|---|---|---|---|---|---|")
    for task in sorted(counts, key=lambda t: (t == "all", t)):
        n, cropped, bottom, clipped, held, flipped = counts[task]
        result["tasks"][task] = {"samples": int(n), "table_cropped": cropped / n, "target_on_bottom_row": bottom / n, "clipped": clipped / n,
                                 "held": held / n, "held_flipped": flipped / held if held else 0.0}
        print(f"| {task} | {int(n)} | {100 * cropped / n:.1f} % | {100 * bottom / n:.1f} % | {100 * clipped / n:.2f} % | "
              f"{100 * held / n:.1f} % | {100 * flipped / max(held, 1):.1f} % |")
    write_result(args.out, result)
    return result


if __name__ == "__main__":
    main()
