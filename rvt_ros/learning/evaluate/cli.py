"""`rvt-ros eval`: the command line (rvt_ros.learning.evaluate describes it)."""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

import torch

from rvt_ros.core import seeds as seed_registry
from rvt_ros.core.limits import MAX_STEPS
from rvt_ros.learning.evaluate.config import DEFAULT_SEED_START, EvalConfig, SeedOverlapError
from rvt_ros.learning.evaluate.curve import curve
from rvt_ros.learning.evaluate.run import evaluate
from rvt_ros.sim import tasks as registry


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="rvt-ros eval", description=__doc__.split("\n\n")[0],
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--checkpoint", help="checkpoint folder (rvt_ros.policy.checkpoint)")
    p.add_argument("--curve", metavar="RUN_DIR", help="evaluate every intermediate checkpoint of a training run instead")
    p.add_argument("--tasks", nargs="+", default=["all"], help="task names or 'all' (default)")
    p.add_argument("--episodes", type=int, default=25, help="episodes per task and repeat (default 25)")
    p.add_argument("--seeds", type=int, default=DEFAULT_SEED_START, metavar="S",
                   help=f"first seed (default {DEFAULT_SEED_START}, the {seed_registry.VALIDATION} range; "
                        f"report results from the {seed_registry.TEST} range); must not overlap the training seeds")
    p.add_argument("--repeats", type=int, default=1, help="repeats, each a fresh block of --episodes seeds (default 1)")
    p.add_argument("--groups", type=int, default=5, help="seed groups for the std when --repeats is 1 (default 5)")
    p.add_argument("--max-steps", type=int, default=MAX_STEPS, help=f"keyframes per episode at most (<= {MAX_STEPS})")
    p.add_argument("--variations", type=int, nargs="+", help="variations (default: all; variation = list[seed %% len])")
    p.add_argument("--command", help="evaluate with this free-text command (one task)")
    p.add_argument("--paraphrases", action="store_true", help="use the scenes' paraphrased descriptions instead of the canonical one")
    p.add_argument("--allow-untrained", action="store_true", help="without --checkpoint: a random cpu-preset model (fixed seed)")
    p.add_argument("--baselines", default="run", help="'run' (expert + replay on the same scenes), 'none', or a baselines.json")
    p.add_argument("--camera-size", type=int, default=128, help="simulated camera width = height, px (default 128)")
    p.add_argument("--precision", default="fp32", choices=["fp32", "bf16"])
    p.add_argument("--test-time-shifts", type=int, metavar="K",
                   help="decide from K copies of the scene moved over the patch grid (default: the checkpoint's; 1 = the views alone)")
    p.add_argument("--threads", type=int, help="torch threads (default: torch's)")
    p.add_argument("--workers", type=int, default=1, help="processes for the in-process episodes and baselines, each with "
                   "its own simulator and 1 torch thread (default 1)")
    p.add_argument("--ros", action="store_true", help="run the episodes through the ROS node graph")
    p.add_argument("--compare", action="store_true", help="with --ros: also in process, and report the agreement")
    p.add_argument("--out", default="eval", help="output folder (default eval/)")
    p.add_argument("--no-progress", action="store_true")
    return p


def main(argv: list[str] | None = None, ros_episodes=None) -> int:
    """`rvt-ros eval` in process; ros_episodes (see evaluate()) comes from the ROS layer's entry point."""
    p = build_parser()
    a = p.parse_args(argv)
    if a.threads:
        torch.set_num_threads(a.threads)
    names = list(registry.task_names()) if a.tasks == ["all"] else list(a.tasks)
    if not (a.checkpoint or a.curve or a.allow_untrained):
        p.error("give --checkpoint DIR, --curve RUN_DIR, or --allow-untrained")
    if a.episodes < 1 or a.repeats < 1 or a.groups < 1 or a.workers < 1 or not 1 <= a.max_steps <= MAX_STEPS or a.seeds < 0:
        p.error(f"--episodes, --repeats, --groups, --workers must be >= 1, --max-steps in 1..{MAX_STEPS}, --seeds >= 0")
    if a.test_time_shifts is not None and a.test_time_shifts < 1:
        p.error("--test-time-shifts must be >= 1")
    config = EvalConfig(checkpoint=a.checkpoint, tasks=names, episodes=a.episodes, seed_start=a.seeds, repeats=a.repeats, groups=a.groups,
                        max_steps=a.max_steps, variations=a.variations, command=a.command, paraphrases=a.paraphrases,
                        allow_untrained=a.allow_untrained, baselines=a.baselines, camera_size=a.camera_size, precision=a.precision,
                        test_time_shifts=a.test_time_shifts, out=a.out, ros=a.ros, compare=a.compare, workers=a.workers)
    log = lambda m: print(m, flush=True)  # noqa: E731
    try:
        if a.curve:
            result = curve(config, a.curve, log=log, progress=not a.no_progress)
            for pt in result["points"]:
                print(f"step {pt['step']}: {pt['samples_seen']} samples: success {pt['success']:.2f} ± {pt['std'] or 0:.2f}")
            print(f"curve: {Path(a.out) / 'curve.png'}, {Path(a.out) / 'curve.json'}")
            return 0
        summary = evaluate(config, log=log, progress=not a.no_progress, ros_episodes=ros_episodes)
    except SeedOverlapError as e:
        print(f"rvt-ros eval: {e}", file=sys.stderr)
        return 2
    except (ValueError, FileNotFoundError) as e:
        print(f"rvt-ros eval: {e}", file=sys.stderr)
        return 2
    print(summary["markdown"])
    if "agreement" in summary:
        ag = summary["agreement"]
        print(f"ROS vs in process: first actions at most {ag['max_position_m']} m / {ag['max_rotation_deg']} deg apart, "
              f"flags agree {ag['first_action_flags_agree']}, outcomes agree {ag['outcome_agreement']}")
    print(f"seeds: {summary['seed_check']}; {seed_registry.describe(s for _, _, s, _ in config.scenes())}")
    print(f"wrote {Path(a.out) / 'eval.md'}, eval.json, eval.png")
    return 0


if __name__ == "__main__":
    sys.exit(main())
