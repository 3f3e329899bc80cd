"""The training seeds of a checkpoint (from its training metadata, or its bags), so that an
evaluation can refuse to test on them."""
from __future__ import annotations

from pathlib import Path

from rvt_ros.data.bag import find_bags, read_metadata, recorded_episode
from rvt_ros.data.recording import parse_episode_name
from rvt_ros.learning.evaluate.config import EvalConfig


def bag_episode(bag: Path) -> tuple[str, int, int] | None:
    """(task, variation, seed) of a bag folder: its metadata.yaml episode record, else its name."""
    ep = recorded_episode(read_metadata(bag))
    if ep:
        try:
            return str(ep["task"]), int(ep["variation"]), int(ep["seed"])
        except (KeyError, TypeError, ValueError):
            pass
    return parse_episode_name(bag.name)


def training_seeds(checkpoint_config: dict) -> tuple[set[tuple[str, int]] | None, str]:
    """{(task, seed)} the checkpoint was trained on, and where that came from; (None, why) when unknown."""
    training = checkpoint_config.get("training") or {}
    data = training.get("data") or {}
    pairs: set[tuple[str, int]] = set()
    listed = data.get("episodes") or training.get("episodes")
    if listed:
        for e in listed:
            pairs.add((str(e["task"]), int(e["seed"])))
        return pairs, "checkpoint training.data.episodes"
    seeds = training.get("seeds") or data.get("seeds")
    if isinstance(seeds, dict):
        for t, ss in seeds.items():
            pairs.update((str(t), int(s)) for s in ss)
        return pairs, "checkpoint training.seeds"
    roots = data.get("data") or []
    if isinstance(roots, str):
        roots = [roots]
    if not roots:
        return None, "the checkpoint has no training data record"

    missing = []
    for root in roots:
        try:
            bags = find_bags(root)
        except FileNotFoundError:
            missing.append(str(root))
            continue
        for b in bags:
            ep = bag_episode(b)
            if ep is not None:
                pairs.add((ep[0], ep[2]))
    if missing and not pairs:
        return None, f"the training data {missing} is not here"
    return pairs, "the training bags" + (f" (missing: {missing})" if missing else "")


def seed_overlap(config: EvalConfig, trained: set[tuple[str, int]]) -> list[tuple[str, int]]:
    return sorted({(t, s) for t, _, s, _ in config.scenes()} & trained)
