"""`rvt-ros eval`: the command line (rvt_ros.learning.evaluate describes it)."""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

import torch

from rvt_ros.core import seeds as seed_registry
from rvt_ros.core.arguments import add_arguments, from_arguments
from rvt_ros.core.limits import MAX_STEPS
from rvt_ros.learning.evaluate.config import EvalConfig, SeedOverlapError
from rvt_ros.learning.evaluate.curve import curve
from rvt_ros.learning.evaluate.run import evaluate


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="rvt-ros eval", description=__doc__.split("\n\n")[0],
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    add_arguments(p, EvalConfig, flags={"seed_start": "--seeds"}, skip=("untrained_seed", "ros_timeout_s"))
    p.add_argument("--curve", metavar="RUN_DIR", help="evaluate every intermediate checkpoint of a training run instead")
    p.add_argument("--threads", type=int, help="torch threads (default: torch's)")
    p.add_argument("--no-progress", action="store_true")
    return p


def main(argv: list[str] | None = None, ros_episodes=None) -> int:
    """`rvt-ros eval` in process; ros_episodes (see evaluate()) comes from the ROS layer's entry point."""
    p = build_parser()
    a = p.parse_args(argv)
    if a.threads:
        torch.set_num_threads(a.threads)
    if not (a.checkpoint or a.curve or a.allow_untrained):
        p.error("give --checkpoint DIR, --curve RUN_DIR, or --allow-untrained")
    if a.episodes < 1 or a.repeats < 1 or a.groups < 1 or a.workers < 1 or not 1 <= a.max_steps <= MAX_STEPS or a.seed_start < 0:
        p.error(f"--episodes, --repeats, --groups, --workers must be >= 1, --max-steps in 1..{MAX_STEPS}, --seeds >= 0")
    if a.test_time_shifts is not None and a.test_time_shifts < 1:
        p.error("--test-time-shifts must be >= 1")
    config = from_arguments(EvalConfig, a)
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
