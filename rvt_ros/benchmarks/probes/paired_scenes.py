"""Demonstrations that show each scene once per variation (a diagnostic: do the words get read then?).

    python -m rvt_ros.benchmarks.probes.paired_scenes --task open_drawer --seeds 0:33 --out /tmp/rvt_data/paired_drawer

A scene's layout is drawn from (seed, variation) (rvt_ros.sim.tasks.scene_rng), so no two
demonstrations of `rvt-ros generate` show the same scene with different commands, and a small
model can learn each training scene's target without reading its command. Here the layout comes
from the seed alone (variation 0's layout of that seed), and every variation of each seed is
recorded, variation k into <out>/v<k> (generate counts the bags of a seed in its folder as done).
For training, it made no clear difference to the drawer diagnostic (docs/experiments/E005); as
probe data it gives every scene under each of its commands.

The bags' /sim/episode still names (task, variation, seed), and the rest of rvt_ros rebuilds that
key with the usual layout: use these bags for training, not to rebuild scenes (the ROS camera
mirror, rvt_ros/benchmarks/probes/grounding.py). One process (the layout rule is replaced in this one only).
"""
from __future__ import annotations

import argparse
from pathlib import Path
from unittest import mock

import numpy as np

from rvt_ros.learning.generate import GenerateConfig, generate
from rvt_ros.sim import tasks as registry


def shared_layout_rng(seed: int, variation: int) -> np.random.Generator:
    """scene_rng with the variation left out: every variation of a seed gets variation 0's layout."""
    return np.random.default_rng(np.random.SeedSequence([int(seed), 0]))


def main(argv=None) -> list[dict]:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--task", required=True)
    ap.add_argument("--seeds", required=True, help="START:STOP, the scenes (each recorded once per variation)")
    ap.add_argument("--out", required=True)
    ap.add_argument("--cameras", nargs="+", default=list(GenerateConfig.cameras))
    ap.add_argument("--size", type=int, default=GenerateConfig.size, help="camera width = height, px")
    ap.add_argument("--no-progress", action="store_true")
    args = ap.parse_args(argv)
    start, stop = (int(s) for s in args.seeds.split(":"))
    summaries = []
    with mock.patch.object(registry, "scene_rng", shared_layout_rng):
        for v in range(registry.get_task(args.task).num_variations()):
            config = GenerateConfig(tasks=[args.task], episodes=stop - start, out=str(Path(args.out) / f"v{v}"), variations=[v],
                                    seed_start=start, seed_stop=stop, cameras=tuple(args.cameras), size=args.size)
            summary = generate(config, log=lambda m: print(m, flush=True), progress=not args.no_progress)
            task = summary["tasks"][0]
            print(f"variation {v}: {task['bags']} bags in {config.out}, {task['failed']} failed attempts")
            summaries.append(summary)
    return summaries


if __name__ == "__main__":
    main()
