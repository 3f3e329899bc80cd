"""The training samples: bag metadata, the held-out split, the task-balanced sampler whose batch of
step k is a pure function of (seed, k), and the labelled batches the trainer renders."""
from __future__ import annotations

import re
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np
import torch

from rvt_ros.core import topics
from rvt_ros.data.bag import episode_messages, open_reader, read_metadata
from rvt_ros.data.dataset import BagDataset, DatasetConfig
from rvt_ros.learning.train.config import TrainConfig
from rvt_ros.policy.grounding import SceneObjects, color_words
from rvt_ros.policy.proprio import FIELDS as PROPRIO_FIELDS
from rvt_ros.policy.wordings import WORDING_EXAMPLES, WORDINGS_FILE, WordingFamilies, load_wordings


def bag_metadata(bag, episode: dict | None = None) -> dict:
    """{"task", "variation", "seed", "description", "descriptions", "kinds", "colors", "cameras"} of one
    bag: its /sim/episode (`episode`, as the dataset read it, else the bag's first) with the scene's
    words and the kinds and colours of its bodies, and the camera names with depth images (task None,
    lists empty when the bag has no /sim/episode). The topics come from metadata.yaml, so a bag is
    opened only when `episode` is not given."""
    meta = {"task": None, "variation": None, "seed": None, "description": None, "descriptions": [], "kinds": [], "colors": [],
            "cameras": []}
    listed = read_metadata(bag).get("topics_with_message_count") or []
    present = {t["topic_metadata"]["name"] for t in listed if t.get("message_count", 1)}
    if episode is None or not present:
        with open_reader(bag) as reader:
            present = present or {c.topic for c in reader.connections}
            messages = episode_messages(reader) if episode is None else [episode]
            episode = messages[0] if messages else None
    meta["cameras"] = topics.cameras_in(present)
    if episode:
        meta.update(episode_meta(episode))
    return meta


def episode_meta(episode: dict) -> dict:
    """A /sim/episode's {"task", "variation", "seed", "description", "descriptions", "kinds", "colors"}."""
    objects = SceneObjects.from_episode(episode)
    return {**{k: episode.get(k) for k in ("task", "variation", "seed", "description")},
            "descriptions": list(episode.get("descriptions") or []),
            "kinds": sorted(objects.kinds) if objects else [], "colors": sorted(objects.colors) if objects else []}


def scene_facts(metas: list[dict], families: WordingFamilies) -> dict:
    """{task: {"kinds": the body kinds every training scene of the task has, "colors": the colours
    its scenes show, "free_colors": colour words its commands' wordings use that no body of their
    scene has ("the grey tray")}}: what a command of the task needs of a scene (rvt_ros.policy.grounding)."""
    vocabulary = color_words()
    out = {}
    for m in metas:
        if m["task"] is None or not m["kinds"]:
            continue
        facts = out.setdefault(m["task"], {"kinds": set(m["kinds"]), "colors": set(), "free_colors": set()})
        facts["kinds"] &= set(m["kinds"])
        facts["colors"] |= set(m["colors"])
        if m["description"]:
            words = {w for text in families.examples(m["description"], WORDING_EXAMPLES) for w in re.findall(r"[a-z]+", text.lower())}
            facts["free_colors"] |= (words & vocabulary) - set(m["colors"])
    return {t: {k: sorted(v) for k, v in f.items()} for t, f in sorted(out.items())}


def language_record(task_of: dict, families: WordingFamilies, facts: dict) -> dict:
    """A checkpoint's "language" record (rvt_ros.policy.grounding): task_of {command: task} of the
    commands trained on, with examples of their wordings, the wording settings and the scene facts."""
    commands = [{"task": task, "command": c, "wordings": families.examples(c, WORDING_EXAMPLES)}
                for c, task in sorted(task_of.items(), key=lambda kv: (kv[1], kv[0]))]
    return {"wordings": asdict(families.config), "commands": commands, "scenes": facts}


def wording_families(metas: list[dict], config: TrainConfig, data_paths=(), log=print) -> WordingFamilies:
    """The families of the commands the bags carry: each scene's descriptions (canonical first), then
    the wordings of a wordings.yaml at the top of a data folder and of config.wordings_file."""
    families = WordingFamilies(config=config.wording_config)
    for m in metas:
        if m["description"]:
            families.add_scene([m["description"], *m["descriptions"][1:]])
    files = [Path(p) / WORDINGS_FILE for p in data_paths if (Path(p) / WORDINGS_FILE).is_file()]
    files += [Path(config.wordings_file)] if config.wordings_file else []
    for path in files:
        extra = load_wordings(path)
        for command, wordings in extra.items():
            families.add(command, wordings)
        log(f"wordings: {sum(map(len, extra.values()))} of {len(extra)} commands from {path}")
    return families


class TaskBalancedSampler:
    """Global batches drawn over tasks (uniformly, or in proportion to `weights`), then uniformly over
    the chosen task's samples.

    tasks: the task name of every sample. batch(step, size) -> (size,) int64 sample indices, a pure
    function of (seed, step); shard(indices, rank, world) is that rank's slice. With first_share > 0,
    that share of each task's draws comes from its samples flagged in `first` (the first decisions).
    weights: {task: relative weight}; tasks not named weigh 1; a name with no samples is an error."""

    def __init__(self, tasks: list[str], seed: int = 0, first=None, first_share: float = 0.0, weights: dict | None = None):
        if not tasks:
            raise ValueError("no training samples")
        self.seed = int(seed)
        self.first_share = float(first_share)
        self.task_names = sorted(set(tasks))
        self.by_task = [np.array([i for i, t in enumerate(tasks) if t == name], dtype=np.int64) for name in self.task_names]
        weights = dict(weights or {})
        unknown = sorted(set(weights) - set(self.task_names))
        if unknown:
            raise ValueError(f"task_weights name tasks with no training samples: {unknown} (tasks: {self.task_names})")
        w = np.array([float(weights.get(name, 1.0)) for name in self.task_names])
        if not w.sum() > 0:
            raise ValueError(f"task_weights leave no task to sample: {weights}")
        # None when uniform, so that batches stay those of runs made before this option
        self.task_p = None if np.all(w == w[0]) else w / w.sum()
        first = np.zeros(len(tasks), dtype=bool) if first is None else np.asarray(first, dtype=bool)
        self.first_by_task = [ids[first[ids]] for ids in self.by_task]

    def batch(self, step: int, size: int) -> np.ndarray:
        rng = np.random.default_rng([self.seed, int(step), 0])
        if self.task_p is None:
            chosen = rng.integers(0, len(self.by_task), size)
        else:
            chosen = rng.choice(len(self.by_task), size, p=self.task_p)
        out = []
        for t in chosen:
            pool = self.by_task[t]
            # no extra draw at share 0, so batches stay those of runs made before this option
            if self.first_share > 0 and len(self.first_by_task[t]) and rng.random() < self.first_share:
                pool = self.first_by_task[t]
            out.append(pool[rng.integers(0, len(pool))])
        return np.array(out, dtype=np.int64)

    @staticmethod
    def shard(indices: np.ndarray, rank: int, world_size: int) -> np.ndarray:
        if len(indices) % world_size:
            raise ValueError(f"batch of {len(indices)} does not split over {world_size} processes")
        per = len(indices) // world_size
        return indices[rank * per : (rank + 1) * per]


@dataclass
class Batch:
    """One model input + targets. views (B, V, 7, S, S), proprio (B, P), lang (B, L, D), lang_mask (B, L),
    targets (rvt_ros.policy.losses.make_targets), and the (augmented) actions for metrics."""

    views: torch.Tensor
    proprio: torch.Tensor
    lang: torch.Tensor
    lang_mask: torch.Tensor
    targets: dict
    positions: np.ndarray
    quaternions: np.ndarray
    gripper_open: np.ndarray
    ignore_collisions: np.ndarray
    indices: np.ndarray

    def __len__(self) -> int:
        return len(self.indices)


#: Fewer episodes than this are all trained on when no --heldout is given: holding one out would
#: take a large share of the data (one of two is half) for a held-out error of one episode.
MIN_EPISODES_TO_HOLD_OUT = 10


def split_heldout(bags: list, fraction: float, seed: int) -> tuple[list[int], list[int]]:
    """Bag indices -> (train, heldout): whole episodes are held out (never keyframes of a training
    episode), at least one when `fraction` > 0; none with fewer than MIN_EPISODES_TO_HOLD_OUT bags."""
    n = len(bags)
    if n < MIN_EPISODES_TO_HOLD_OUT or fraction <= 0:
        return list(range(n)), []
    k = max(1, int(round(fraction * n)))
    order = np.random.default_rng([seed, 1]).permutation(n)
    held = sorted(int(i) for i in order[:k])
    return [i for i in range(n) if i not in held], held


class SampleSet:
    """A list-like view of samples with their task names. items: indexable samples (Sample)."""

    def __init__(self, items, tasks: list[str]):
        self.items, self.tasks = items, list(tasks)

    def __len__(self) -> int:
        return len(self.tasks)

    def __getitem__(self, i):
        return self.items[int(i)]


def held_orientations(samples, i: int) -> list[np.ndarray]:
    """The orientations the tool kept its grasp through before sample i's target, oldest (the grasp)
    first: the held argument of rvt_ros.data.augmentation.augment. [] when the gripper is open at
    the sample's observation. The samples of an episode are consecutive, in step order."""
    gripper_open = PROPRIO_FIELDS.index("gripper_open")  # the last commanded gripper state, 1 = open
    chain = []
    s = samples[i]
    while s.proprio[gripper_open] < 0.5 and i > 0:
        previous = samples[i - 1]
        if previous.bag != s.bag or previous.step != s.step - 1:
            break
        chain.append(np.asarray(previous.quaternion, dtype=float))
        s, i = previous, i - 1
    return chain[::-1]


def load_data(paths, config: TrainConfig, cache_dir, log=print, keep_bags: int = 1 << 30):
    """Bags under paths -> (BagDataset, per-sample task names, per-bag metadata, per-sample bag number).

    keep_bags: bags whose samples stay in memory once loaded. Training keeps all of them: random
    task-uniform batches would otherwise re-read a bag's npz for nearly every sample."""
    ds_config = DatasetConfig(cameras=tuple(config.cameras) if config.cameras else None, workspace_center=config.workspace_center,
                              workspace_size_m=config.workspace_size_m, max_steps=config.max_steps)
    ds = BagDataset(paths, ds_config, cache_dir=cache_dir, log=log, keep_bags=keep_bags)
    metas = [bag_metadata(b, e) for b, e in zip(ds.bags, ds.episodes)]
    bag_number = {str(b): k for k, b in enumerate(ds.bags)}
    bag_of = [bag_number[ds[i].bag] for i in range(len(ds))]
    tasks = [metas[b]["task"] or ds[i].command for i, b in enumerate(bag_of)]
    return ds, tasks, metas, bag_of


class Subset:
    """The samples of `data` at `indices`, in that order (the training or the held-out episodes)."""

    def __init__(self, data, indices):
        self.data, self.indices = data, list(indices)

    def __len__(self):
        return len(self.indices)

    def __getitem__(self, i):
        return self.data[self.indices[int(i)]]
