"""What the probes of a checkpoint's own demonstrations share (language_probe.py, rotation_probe.py,
first_decision_probe.py): their command-line options, and the agent, the dataset and the bags per
task those options name.

    ap = argparse.ArgumentParser(); add_arguments(ap, bags_per_task=6); args = ap.parse_args()
    agent, ds, bags_of = load(args)    # bags_of: task -> bag indices into ds, registered tasks only
"""
from __future__ import annotations

import argparse

from rvt_ros.data.dataset import BagDataset, DatasetConfig
from rvt_ros.policy.agent import Agent
from rvt_ros.sim import tasks as registry


def add_arguments(ap: argparse.ArgumentParser, bags_per_task: int) -> None:
    ap.add_argument("--checkpoint", required=True)
    ap.add_argument("--test-time-shifts", type=int, default=None, help="copies of the scene per decision (default: the checkpoint's)")
    ap.add_argument("--data", nargs="+", required=True, help="bag files or folders")
    ap.add_argument("--cache-dir", default=None)
    ap.add_argument("--bags-per-task", type=int, default=bags_per_task)
    ap.add_argument("--out", default=None, help="JSON file")


def load(args) -> tuple[Agent, BagDataset, dict[str, list[int]]]:
    """-> the checkpoint's agent, the samples of --data as it reads them, and per registered task
    --bags-per-task of its bags, spread over them in name order."""
    agent = Agent.from_checkpoint(args.checkpoint, test_time_shifts=args.test_time_shifts)
    ds = BagDataset(args.data, DatasetConfig.for_agent(agent), cache_dir=args.cache_dir, log=lambda *a, **k: None, keep_bags=2)
    bags_of = {task: bags for task, bags in ds.bags_by_task(args.bags_per_task).items() if task in registry.task_names()}
    return agent, ds, bags_of
