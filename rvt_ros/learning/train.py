"""`rvt-ros train`: train RVT (MVT) from demonstration bags.

    rvt-ros train --data bags/ [more/...] --config cpu|paper|FILE.yaml --out runs/cpu \
        [--steps N] [--batch-size B] [--lr LR] [--seed S] [--heldout DIR...] [--resume] [--stop-at STEP]
        [--init-from CHECKPOINT]   # fine-tune: start from a checkpoint's weights (fresh optimizer and schedule)
    torchrun --nproc_per_node 4 -m rvt_ros.learning.train --data ... --config paper --out runs/paper

What a step does (paper section 3, "Training"):
    sample a global batch, uniform over tasks or by task_weights (then uniform over a task's keyframes) -> this rank's shard
    -> SE(3) augmentation of cloud + action (rvt_ros.data.augmentation) -> OrthoRenderer.render_batch
    -> MVT -> the paper's losses (rvt_ros.policy.losses) -> LAMB step, lr = warm-up + cosine schedule.
The batch of step k and its augmentation are a pure function of (seed, k), the same for any number of
processes, so a resumed or re-run training sees exactly the same data.

Config: `cpu` / `paper` presets (TrainConfig.preset) or a YAML file with TrainConfig fields, e.g.
    preset: cpu          # start from this preset; the keys below override it
    batch_size: 16       # global batch (all processes); lr defaults to 2.4e-4 * batch_size / 24
    steps: 20000
    model: {attention_dim: 256}       # MVTConfig overrides
    augmentation: {yaw_deg: 30}       # AugmentationConfig overrides

Outputs in --out (rank 0 only):
    checkpoint/              latest checkpoint (rvt_ros.policy.checkpoint: model.safetensors + config.json)
    checkpoints/step_NNNNNNN intermediate checkpoints, every checkpoint_every steps
    state/                   resume state: model + optimizer (safetensors), step, RNG, config (state.json)
    log.jsonl                one JSON row per logged train step and per evaluation
    tensorboard/             TensorBoard scalars (when the tensorboard package is installed)
    loss_curve.png           total and per-head losses and held-out errors over the steps
    train_config.yaml        the resolved configuration

Multi-process: under torchrun (RANK / WORLD_SIZE / LOCAL_RANK set) the model is wrapped in
DistributedDataParallel, gloo on CPU, nccl on GPU; each rank takes its slice of every global batch.
"""
from __future__ import annotations

import argparse
import hashlib
import json
import os
import shutil
import sys
import time
from dataclasses import asdict, dataclass, field, fields, replace
from datetime import timedelta
from pathlib import Path

import numpy as np
import torch
import yaml
from matplotlib.figure import Figure
from safetensors.torch import load_file, save_file
from torch.nn.parallel import DistributedDataParallel
from tqdm import tqdm

from rvt_ros.core.workspace import Workspace
from rvt_ros.data.augmentation import AugmentationConfig, augment, label
from rvt_ros.data.bag import open_reader
from rvt_ros.data.dataset import BagDataset, DatasetConfig
from rvt_ros.learning.lamb import Lamb
from rvt_ros.learning.metrics import evaluate
from rvt_ros.learning.schedule import WarmupCosine, scaled_lr
from rvt_ros.perception.render import OrthoRenderer
from rvt_ros.policy.checkpoint import CheckpointError, load_checkpoint, make_config, read_config, save_checkpoint
from rvt_ros.policy.losses import LossWeights, make_targets, rvt_losses
from rvt_ros.policy.mvt import MVT, MVTConfig
from rvt_ros.policy.precision import PRECISIONS, native_bf16, resolve_precision
from rvt_ros.policy.proprio import FIELDS as PROPRIO_FIELDS
from rvt_ros.policy.proprio import ProprioSpec
from rvt_ros.policy.text import make_text_encoder

STATE_FORMAT = "rvt_ros.train_state"
STATE_VERSION = 1


# ----------------------------------------------------------------------------------------------
# Configuration


@dataclass
class TrainConfig:
    """Everything a training run is a function of, besides the data. Units: metres, degrees, steps."""

    preset: str = "cpu"  # MVT preset ("cpu" | "paper"); `model` overrides its fields
    model: dict = field(default_factory=dict)
    batch_size: int = 8  # global batch, over all processes
    lr: float | None = None  # None: the paper's 2.4e-4 at batch 24, scaled linearly with batch_size
    steps: int = 20000
    warmup_steps: int = 500
    final_lr: float = 0.0
    weight_decay: float = 1e-6  # LAMB's decoupled weight decay (the official RVT's lambda_weight_l2)
    betas: tuple[float, float] = (0.9, 0.999)
    lamb_clamp_value: float | None = 10.0
    grad_clip_norm: float | None = None
    precision: str = "auto"  # "fp32", "bf16" (autocast) or "auto": bf16 where the device runs it natively
    loss_weights: dict = field(default_factory=dict)  # LossWeights fields; unnamed ones take its defaults
    heatmap_sigma_px: float = 1.5
    augmentation: dict = field(default_factory=dict)  # AugmentationConfig fields; unnamed ones take its defaults
    cameras: list | None = None  # None: every camera in the bags
    workspace_center: tuple[float, float, float] = (0.55, 0.0, 0.315)
    workspace_size_m: float = 0.65
    splat_radius_px: int = 1
    max_steps: int = 25  # proprio's episode length (keyframes)
    text_encoder: str | dict = "minilm"  # a name, or make_text_encoder's dict, e.g. {name: minilm, layers: [0, 6]}
    heldout_fraction: float = 0.1  # of the episodes (bags) when no --heldout data is given (and >= 10 episodes)
    # Share of each task's draws taken from its episodes' first decisions (step 0), the one keyframe
    # that only the command decides (README, "What limits it"); 0 = uniform.
    first_decision_share: float = 0.0
    # Relative sampling weight of a task, by name; unnamed tasks weigh 1. {} = uniform over tasks.
    task_weights: dict = field(default_factory=dict)
    # A checkpoint folder whose weights start the run (fine-tuning; the optimizer and schedule start
    # fresh); its model, views, text encoder and proprio must be the ones this config builds. None: random.
    init_from: str | None = None
    seed: int = 0
    log_every: int = 10
    eval_every: int = 500
    eval_samples: int = 64  # at most this many held-out (and training) samples per evaluation
    checkpoint_every: int = 1000

    def __post_init__(self):
        self.betas = tuple(float(b) for b in self.betas)
        self.workspace_center = tuple(float(c) for c in self.workspace_center)
        if self.precision not in ("auto", *PRECISIONS):
            raise ValueError(f"precision must be auto, fp32 or bf16, got {self.precision!r}")
        for name in ("batch_size", "steps", "log_every", "eval_every", "checkpoint_every"):
            if int(getattr(self, name)) < 1:
                raise ValueError(f"{name} must be >= 1, got {getattr(self, name)}")
        if self.warmup_steps < 0:
            raise ValueError(f"warmup_steps must be >= 0, got {self.warmup_steps}")
        if not 0 <= self.heldout_fraction < 1:
            raise ValueError(f"heldout_fraction must be in [0, 1), got {self.heldout_fraction}")
        if not 0 <= self.first_decision_share < 1:
            raise ValueError(f"first_decision_share must be in [0, 1), got {self.first_decision_share}")
        self.task_weights = {str(k): float(v) for k, v in (self.task_weights or {}).items()}
        bad = {k: v for k, v in self.task_weights.items() if not (np.isfinite(v) and v >= 0)}
        if bad:
            raise ValueError(f"task_weights must be finite and >= 0, got {bad}")
        MVTConfig.preset(self.preset)  # raises on an unknown preset
        # Resolved, so that a saved run (state.json, train_config.yaml) keeps its values when a later
        # version changes a default; `model` stays overrides of its preset (checkpoints hold the whole model).
        self.augmentation = AugmentationConfig(**self.augmentation).to_dict()
        self.loss_weights = asdict(LossWeights(**self.loss_weights))

    @property
    def learning_rate(self) -> float:
        return float(self.lr) if self.lr is not None else scaled_lr(self.batch_size)

    @property
    def augmentation_config(self) -> AugmentationConfig:
        return AugmentationConfig(**self.augmentation)

    @property
    def workspace(self) -> Workspace:
        return Workspace(self.workspace_center, self.workspace_size_m)

    @property
    def model_config(self) -> MVTConfig:
        """The preset with this config's `model` overrides (the Trainer adds the workspace and text encoder)."""
        return MVTConfig.from_dict({**MVTConfig.preset(self.preset).to_dict(), **self.model})

    def to_dict(self) -> dict:
        d = asdict(self)
        d["betas"], d["workspace_center"] = list(self.betas), list(self.workspace_center)
        return d

    @classmethod
    def from_dict(cls, d: dict) -> "TrainConfig":
        unknown = sorted(set(d) - {f.name for f in fields(cls)})
        if unknown:
            raise ValueError(f"unknown training config keys: {unknown}")
        return cls(**d)

    @classmethod
    def preset_config(cls, name: str) -> "TrainConfig":
        if name == "cpu":
            return cls(preset="cpu")
        if name == "paper":  # paper section 3: batch 24, lr 2.4e-4, 100k steps, 2k warm-up
            return cls(preset="paper", batch_size=24, steps=100_000, warmup_steps=2000, precision="fp32", splat_radius_px=0,
                       text_encoder="minilm", eval_every=2000, checkpoint_every=5000, log_every=50)
        raise ValueError(f"unknown training preset {name!r}; choose cpu, paper or a YAML file")

    @classmethod
    def load(cls, spec: str) -> "TrainConfig":
        """`cpu`, `paper` or a YAML file (its `preset` key, default cpu, gives the base values)."""
        if spec in ("cpu", "paper"):
            return cls.preset_config(spec)

        path = Path(spec)
        if not path.is_file():
            raise ValueError(f"--config {spec!r} is neither cpu, paper nor a YAML file")
        data = yaml.safe_load(path.read_text()) or {}
        if not isinstance(data, dict):
            raise ValueError(f"{path}: a training config must be a mapping")
        base = cls.preset_config(data.get("preset", "cpu")).to_dict()
        return cls.from_dict({**base, **data})


# ----------------------------------------------------------------------------------------------
# Data


def bag_metadata(bag) -> dict:
    """{"task", "variation", "seed", "cameras"} of one bag: the first /sim/episode message and the
    camera names with depth images (task None when the bag has no /sim/episode)."""
    meta = {"task": None, "variation": None, "seed": None, "cameras": []}
    with open_reader(bag) as reader:
        topics = {c.topic for c in reader.connections}
        meta["cameras"] = sorted({t.split("/")[2] for t in topics if t.startswith("/cameras/") and t.endswith("/depth/image_raw")})
        conns = [c for c in reader.connections if c.topic == "/sim/episode"]
        if not conns:  # (an empty list would mean every connection to rosbags)
            return meta
        for conn, _, raw in reader.messages(connections=conns):
            try:
                episode = json.loads(reader.deserialize(raw, conn.msgtype).data)
            except ValueError:
                continue
            meta.update({k: episode.get(k) for k in ("task", "variation", "seed")})
            break
    return meta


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
    metas = [bag_metadata(b) for b in ds.bags]
    bag_number = {str(b): k for k, b in enumerate(ds.bags)}
    bag_of = [bag_number[ds[i].bag] for i in range(len(ds))]
    tasks = [metas[b]["task"] or ds[i].command for i, b in enumerate(bag_of)]
    return ds, tasks, metas, bag_of


# ----------------------------------------------------------------------------------------------
# Distributed


@dataclass
class Distributed:
    rank: int = 0
    world_size: int = 1
    local_rank: int = 0

    @property
    def enabled(self) -> bool:
        return self.world_size > 1

    @property
    def main(self) -> bool:
        return self.rank == 0

    @classmethod
    def from_env(cls) -> "Distributed":
        """torchrun's RANK / WORLD_SIZE / LOCAL_RANK (absent: one process)."""
        return cls(int(os.environ.get("RANK", 0)), int(os.environ.get("WORLD_SIZE", 1)), int(os.environ.get("LOCAL_RANK", 0)))

    def init(self, device: torch.device) -> None:
        if self.enabled and not torch.distributed.is_initialized():
            # long timeout: rank 0 may be building the sample cache while the others wait
            torch.distributed.init_process_group("nccl" if device.type == "cuda" else "gloo", rank=self.rank,
                                                 world_size=self.world_size, timeout=timedelta(hours=3))

    def close(self) -> None:
        if self.enabled and torch.distributed.is_initialized():
            torch.distributed.destroy_process_group()


# ----------------------------------------------------------------------------------------------
# Training state (resume): safetensors for tensors, JSON for the rest -- no pickle


def _flatten_optimizer(state_dict: dict) -> tuple[dict, dict]:
    tensors, plain = {}, {"param_groups": state_dict["param_groups"], "state": {}}
    for index, values in state_dict["state"].items():
        plain["state"][str(index)] = {}
        for name, value in values.items():
            if torch.is_tensor(value):
                tensors[f"state.{index}.{name}"] = value.detach().cpu().contiguous()
            else:
                plain["state"][str(index)][name] = value
    return tensors, plain


def _unflatten_optimizer(tensors: dict, plain: dict) -> dict:
    state = {int(i): dict(v) for i, v in plain["state"].items()}
    for key, value in tensors.items():
        _, index, name = key.split(".", 2)
        state.setdefault(int(index), {})[name] = value
    return {"state": state, "param_groups": plain["param_groups"]}


def save_state(folder, model: MVT, optimizer, step: int, config: TrainConfig, extra: dict) -> Path:
    """Write the resume state into `folder` atomically (a new folder swapped in)."""
    folder = Path(folder)
    tmp, old = folder.with_name(folder.name + ".tmp"), folder.with_name(folder.name + ".old")
    shutil.rmtree(tmp, ignore_errors=True)
    tmp.mkdir(parents=True)
    save_file({k: v.detach().cpu().contiguous() for k, v in model.state_dict().items()}, str(tmp / "model.safetensors"))
    opt_tensors, opt_plain = _flatten_optimizer(optimizer.state_dict())
    save_file(opt_tensors, str(tmp / "optimizer.safetensors"))
    rng = {"torch": torch.get_rng_state()}
    if torch.cuda.is_available():
        rng.update({f"cuda{i}": s for i, s in enumerate(torch.cuda.get_rng_state_all())})
    save_file(rng, str(tmp / "rng.safetensors"))
    (tmp / "state.json").write_text(json.dumps({
        "format": STATE_FORMAT, "version": STATE_VERSION, "step": int(step), "config": config.to_dict(),
        "optimizer": opt_plain, **extra}, indent=1))
    if folder.exists():
        shutil.rmtree(old, ignore_errors=True)
        folder.rename(old)
    tmp.rename(folder)
    shutil.rmtree(old, ignore_errors=True)
    return folder


def read_state(folder) -> dict:
    """-> {"step", "config", "model" (state dict), "optimizer" (state dict), "rng", ...}. Falls back to
    the previous state when a save was interrupted between the swap steps."""
    folder = Path(folder)
    if not (folder / "state.json").is_file() and (folder.with_name(folder.name + ".old") / "state.json").is_file():
        folder = folder.with_name(folder.name + ".old")
    if not (folder / "state.json").is_file():
        raise FileNotFoundError(f"no training state in {folder} (nothing to resume)")
    meta = json.loads((folder / "state.json").read_text())
    if meta.get("format") != STATE_FORMAT:
        raise ValueError(f"{folder}/state.json is not a {STATE_FORMAT}")
    meta["model"] = load_file(str(folder / "model.safetensors"))
    meta["optimizer"] = _unflatten_optimizer(load_file(str(folder / "optimizer.safetensors")), meta["optimizer"])
    meta["rng"] = load_file(str(folder / "rng.safetensors"))
    return meta


# ----------------------------------------------------------------------------------------------
# The trainer


class Trainer:
    """Model, optimizer, schedule and batch making for one process.

    train: SampleSet of training samples; heldout: SampleSet or None; out: output folder (None: no files);
    device: torch device; dist: Distributed. `fit()` runs the loop; `make_batch` / `train_step` are the
    pieces (tests, benchmarks)."""

    def __init__(self, config: TrainConfig, train: SampleSet, heldout: SampleSet | None = None, out=None,
                 device: str | torch.device = "cpu", dist: Distributed | None = None, text_encoder=None,
                 cameras: list | None = None, data_info: dict | None = None, log=print):
        self.config, self.train, self.heldout = config, train, heldout
        self.out = Path(out) if out is not None else None
        self.device = torch.device(device)
        self.dist = dist or Distributed()
        self.log = log if self.dist.main else (lambda *a, **k: None)
        self.precision = resolve_precision(config.precision, self.device)  # "fp32" or "bf16"
        if self.precision == "bf16" and not native_bf16(self.device):
            self.log(f"precision bf16 on {self.device}, which has no native bf16: expect it to be slower than fp32 "
                     "(precision auto picks fp32 here)")
        self.cameras = list(cameras or [])
        self.data_info = dict(data_info or {})
        if config.batch_size % self.dist.world_size:
            raise ValueError(f"batch_size {config.batch_size} must be a multiple of the {self.dist.world_size} processes")
        self.workspace = config.workspace
        self.text_encoder = text_encoder or make_text_encoder(config.text_encoder)
        self.model_config = MVTConfig.from_dict({
            **config.model_config.to_dict(), "workspace_center": list(self.workspace.center), "workspace_size_m": self.workspace.size,
            "lang_dim": self.text_encoder.token_dim, "lang_len": self.text_encoder.max_tokens,
        })
        self.renderer = OrthoRenderer(self.workspace, image_size=self.model_config.image_size, splat_radius_px=config.splat_radius_px)
        self.proprio = ProprioSpec(max_steps=config.max_steps)
        self.augmentation = config.augmentation_config
        self.loss_weights = LossWeights(**config.loss_weights)
        first = [train[i].step == 0 for i in range(len(train))] if config.first_decision_share > 0 else None
        self.sampler = TaskBalancedSampler(train.tasks, config.seed, first, config.first_decision_share, config.task_weights)
        self.schedule = WarmupCosine(config.learning_rate, config.warmup_steps, config.steps, config.final_lr)

        torch.manual_seed(config.seed)  # identical initial weights on every rank
        self.model = MVT(self.model_config).to(self.device).train()
        # different dropout streams per rank, reproducible per seed
        torch.manual_seed(config.seed * 1000 + 1 + self.dist.rank)
        self.ddp = None
        if self.dist.enabled:
            ids = [self.device.index] if self.device.type == "cuda" else None
            self.ddp = DistributedDataParallel(self.model, device_ids=ids)
        self.optimizer = Lamb(self.model.parameters(), lr=self.schedule.lr(0), betas=config.betas,
                              weight_decay=config.weight_decay, clamp_value=config.lamb_clamp_value)
        self.step = 0  # optimizer steps taken
        # how the --init-from checkpoint decides (its config.json "inference", e.g. test-time shifts),
        # carried into this run's checkpoints: a fine-tune decides as the model it started from
        self.inference: dict | None = None
        self.history: list[dict] = []
        self._language: dict[str, tuple[torch.Tensor, torch.Tensor]] = {}

    def warm_start(self, path) -> None:
        """Load checkpoint `path`'s weights into the model, after checking it is the model this run
        trains (CheckpointError says what differs). The optimizer and schedule are untouched."""
        ckpt = load_checkpoint(path)
        ours = self.model_config.to_dict()
        theirs = ckpt.model_config.to_dict()
        diffs = [f"model.{k}: checkpoint {theirs[k]!r}, this run {ours[k]!r}" for k in ours if theirs.get(k) != ours[k]]
        diffs += ckpt.views_config_differences(self.renderer.to_config())
        if ckpt.text_encoder_config != self.text_encoder.to_config():
            diffs.append(f"text encoder: checkpoint {ckpt.text_encoder_config}, this run {self.text_encoder.to_config()}")
        if ckpt.proprio != self.proprio:
            diffs.append(f"proprio: checkpoint {ckpt.proprio.to_config()}, this run {self.proprio.to_config()}")
        if diffs:
            raise CheckpointError(f"cannot start from {path}: it is not the model this config trains: " + "; ".join(diffs))
        self.model.load_state_dict(ckpt.model.state_dict())
        self.inference = ckpt.config.get("inference")
        self.log(f"weights from {path} (step {ckpt.metadata.get('step', '?')} of its run)"
                 + (f"; its inference settings {self.inference} go into this run's checkpoints" if self.inference else ""))

    # ---------------------------------------------------------------- batches
    def language(self, commands) -> tuple[torch.Tensor, torch.Tensor]:
        for c in commands:
            if c not in self._language:
                e = self.text_encoder.encode(c)
                self._language[c] = (e.tokens, e.mask)
        return (torch.stack([self._language[c][0] for c in commands]).to(self.device),
                torch.stack([self._language[c][1] for c in commands]).to(self.device))

    def make_batch(self, samples, indices, step: int | None = None, positions=None, augmentation: bool = True) -> Batch:
        """samples[i] for i in indices -> Batch. With augmentation, sample j of the global batch of `step`
        (positions[j]: its place in the global batch) is augmented with rng (seed, step, position)."""
        indices = np.asarray(indices, dtype=np.int64)
        positions = np.arange(len(indices)) if positions is None else np.asarray(positions)
        items = [samples[i] for i in indices]
        points, colors, pos, quat = [], [], [], []
        for j, i, s in zip(positions, indices, items):
            held = held_orientations(samples, i) if self.augmentation.follow_held_yaw else []
            if augmentation and self.augmentation.enabled:
                rng = np.random.default_rng([self.config.seed, int(step), int(j), 1])
                # the cloud goes to the device first, so the transform runs there
                cloud = torch.as_tensor(s.points, dtype=torch.float32).to(self.device)
                a = augment(cloud, s.position, s.quaternion, self.workspace, rng, self.augmentation, held)
                points.append(a.points)
                pos.append(a.position)
                quat.append(a.quaternion)
            else:
                points.append(torch.as_tensor(s.points, dtype=torch.float32, device=self.device))
                pos.append(np.asarray(s.position, dtype=float))
                quat.append(label(s.quaternion, 0.0, held, self.augmentation))
            colors.append(torch.as_tensor(s.colors, dtype=torch.float32, device=self.device))
        views = self.renderer.render_batch(points, colors)
        pos, quat = np.stack(pos), np.stack(quat)
        gripper = np.array([bool(s.gripper_open) for s in items])
        ignore = np.array([bool(s.ignore_collisions) for s in items])
        targets = make_targets(self.renderer, torch.as_tensor(pos, dtype=torch.float32), quat, torch.as_tensor(gripper),
                               torch.as_tensor(ignore), sigma_px=self.config.heatmap_sigma_px)
        targets = {k: v.to(self.device) for k, v in targets.items()}
        lang, mask = self.language([s.command for s in items])
        proprio = torch.as_tensor(np.stack([np.asarray(s.proprio, dtype=np.float32) for s in items]), device=self.device)
        return Batch(views, proprio, lang, mask, targets, pos, quat, gripper, ignore, indices)

    def batch_for_step(self, step: int) -> Batch:
        """This rank's shard of the global batch of `step` (sampled and augmented as a function of (seed, step))."""
        global_indices = self.sampler.batch(step, self.config.batch_size)
        per = self.config.batch_size // self.dist.world_size
        positions = np.arange(self.dist.rank * per, (self.dist.rank + 1) * per)
        return self.make_batch(self.train, global_indices[positions], step, positions)

    # ---------------------------------------------------------------- steps
    def train_step(self, batch: Batch) -> dict[str, float]:
        """One optimizer step on `batch` at the schedule's lr for self.step; returns the losses."""
        lr = self.schedule.apply(self.optimizer, self.step)
        model = self.ddp or self.model
        self.model.train()
        out = model(batch.views, batch.proprio, batch.lang, batch.lang_mask, precision=self.precision)
        losses = rvt_losses(out, batch.targets, self.loss_weights)
        self.optimizer.zero_grad(set_to_none=True)
        losses["total"].backward()
        grad_norm = None
        if self.config.grad_clip_norm:
            grad_norm = float(torch.nn.utils.clip_grad_norm_(self.model.parameters(), self.config.grad_clip_norm))
        self.optimizer.step()
        self.step += 1
        names = list(losses)
        values = torch.stack([losses[k].detach().float() for k in names])
        if self.dist.enabled:  # log the global batch's losses, not this rank's shard
            torch.distributed.all_reduce(values)
            values /= self.dist.world_size
        row = dict(zip(names, values.cpu().tolist()))
        row["lr"] = lr
        if grad_norm is not None:
            row["grad_norm"] = grad_norm
        return row

    def evaluate(self, split: str) -> dict:
        """Offline metrics (rvt_ros.learning.metrics) on up to eval_samples samples, no augmentation."""
        data = self.heldout if split == "heldout" else self.train
        if data is None or len(data) == 0:
            return {}
        n = min(len(data), self.config.eval_samples)
        chosen = np.linspace(0, len(data) - 1, n).round().astype(np.int64)  # spread over episodes, fixed
        per = max(1, self.config.batch_size // self.dist.world_size)
        batches = (self.make_batch(data, chosen[i : i + per], augmentation=False) for i in range(0, n, per))
        return evaluate(self.model, batches, self.renderer, self.precision)

    # ---------------------------------------------------------------- files
    def checkpoint_config(self, training: dict) -> dict:
        config = make_config(self.model_config, self.renderer.to_config(), self.text_encoder.to_config(), self.proprio,
                             self.cameras, self.config.preset, training)
        if self.inference:
            config["inference"] = dict(self.inference)
        return config

    def training_metadata(self) -> dict:
        last = next((r for r in reversed(self.history) if r.get("kind") == "train"), {})
        evals = {r["split"]: {k: v for k, v in r.items() if k not in ("kind", "split")} for r in self.history if r.get("kind") == "eval"}
        return {
            "step": self.step, "steps": self.config.steps, "samples_seen": self.step * self.config.batch_size,
            "batch_size": self.config.batch_size, "lr": self.config.learning_rate, "seed": self.config.seed,
            "world_size": self.dist.world_size, "precision": self.precision, "losses": {k: last[k] for k in ("total", "translation", "rotation", "gripper", "collision") if k in last},
            "metrics": evals, "config": self.config.to_dict(), "data": self.data_info,
            "time": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
        }

    def save(self, intermediate: bool = True) -> None:
        if self.out is None or not self.dist.main:
            return

        config = self.checkpoint_config(self.training_metadata())
        save_checkpoint(self.out / "checkpoint", self.model, config)
        if intermediate:
            save_checkpoint(self.out / "checkpoints" / f"step_{self.step:07d}", self.model, config)
        extra = {"cameras": self.cameras, "data": self.data_info, "inference": self.inference}
        save_state(self.out / "state", self.model, self.optimizer, self.step, self.config, extra)

    def restore(self, state: dict) -> None:
        self.model.load_state_dict(state["model"])
        self.optimizer.load_state_dict(state["optimizer"])
        self.step = int(state["step"])
        self.inference = state.get("inference")
        torch.set_rng_state(state["rng"]["torch"])
        if torch.cuda.is_available():
            cuda = [state["rng"][k] for k in sorted(k for k in state["rng"] if k.startswith("cuda"))]
            if len(cuda) == torch.cuda.device_count():
                torch.cuda.set_rng_state_all(cuda)

    # ---------------------------------------------------------------- the loop
    def fit(self, stop_at: int | None = None) -> list[dict]:
        """Train from self.step to config.steps (or stop_at), logging, evaluating and saving on rank 0."""
        c = self.config
        end = min(c.steps, stop_at) if stop_at is not None else c.steps
        logger = _Logger(self.out, self.dist.main, self.history)
        bar = tqdm(total=end, initial=self.step, desc="train", unit="step", disable=not self.dist.main, dynamic_ncols=True,
                   file=sys.stderr, mininterval=0.5 if sys.stderr.isatty() else 30.0)  # a log file gets a line per 30 s
        window, t_window = [], time.perf_counter()
        try:
            while self.step < end:
                batch = self.batch_for_step(self.step)
                row = self.train_step(batch)
                window.append(row)
                bar.update(1)
                bar.set_postfix(loss=f"{row['total']:.3f}", lr=f"{row['lr']:.2e}")
                if self.step % c.log_every == 0 or self.step == end:
                    elapsed = time.perf_counter() - t_window
                    mean = {k: float(np.mean([r[k] for r in window])) for k in window[0]}
                    mean.update({"kind": "train", "step": self.step, "samples_per_s": len(window) * c.batch_size / max(elapsed, 1e-9)})
                    logger.write(mean)
                    window, t_window = [], time.perf_counter()
                if self.step % c.eval_every == 0 or self.step == c.steps:
                    for split in ("heldout", "train"):
                        metrics = self.evaluate(split) if self.dist.main else {}
                        if metrics:
                            logger.write({"kind": "eval", "split": split, "step": self.step, **metrics})
                if self.step % c.checkpoint_every == 0 or self.step == end:
                    self.save(intermediate=self.step % c.checkpoint_every == 0 or self.step == c.steps)
                    logger.plot()
        finally:
            bar.close()
            logger.close()
        return self.history


class _Logger:
    """log.jsonl + TensorBoard + loss_curve.png, on rank 0. history: the rows so far (all runs)."""

    def __init__(self, out: Path | None, main: bool, history: list):
        self.out, self.main, self.history = out, main and out is not None, history
        self.tb = None
        if self.main:
            out.mkdir(parents=True, exist_ok=True)
            path = out / "log.jsonl"
            if not history and path.exists():  # a resumed run: keep the earlier rows for the curve
                history.extend(json.loads(line) for line in path.read_text().splitlines() if line.strip())
            try:
                from torch.utils.tensorboard import SummaryWriter  # lazy: tensorboard takes seconds to import, only when logging

                self.tb = SummaryWriter(str(out / "tensorboard"))
            except ImportError:  # tensorboard is optional: log.jsonl has the same scalars
                self.tb = None

    def write(self, row: dict) -> None:
        if not self.main:
            return
        self.history.append(row)
        with open(self.out / "log.jsonl", "a") as f:
            f.write(json.dumps(row) + "\n")
        if self.tb is not None:
            prefix = "train" if row["kind"] == "train" else f"eval_{row['split']}"
            for k, v in row.items():
                if k not in ("kind", "split", "step") and isinstance(v, (int, float)):
                    self.tb.add_scalar(f"{prefix}/{k}", v, row["step"])
            self.tb.flush()

    def plot(self) -> None:
        if not self.main:
            return
        plot_curves(self.history, self.out / "loss_curve.png")

    def close(self) -> None:
        if self.tb is not None:
            self.tb.close()


def plot_curves(history: list[dict], path) -> Path:
    """Loss curves (total and per head) and held-out errors over the steps -> PNG."""
    train = [r for r in history if r.get("kind") == "train"]
    evals = [r for r in history if r.get("kind") == "eval"]
    fig = Figure(figsize=(11, 4))
    axes = fig.subplots(1, 2)
    for key in ("total", "translation", "rotation", "gripper", "collision"):
        if train:
            axes[0].plot([r["step"] for r in train], [r[key] for r in train], label=key, lw=1.5 if key == "total" else 1)
    axes[0].set_xlabel("step")
    axes[0].set_ylabel("loss")
    axes[0].set_yscale("log")
    axes[0].legend()
    axes[0].set_title("training losses")
    for split, style in (("heldout", "-o"), ("train", "--x")):
        rows = [r for r in evals if r["split"] == split and "translation_error_mm" in r]
        if rows:
            axes[1].plot([r["step"] for r in rows], [r["translation_error_mm"] for r in rows], style, label=f"{split} translation mm")
            axes[1].plot([r["step"] for r in rows], [r["rotation_error_deg"] for r in rows], style, label=f"{split} rotation deg")
    axes[1].set_xlabel("step")
    axes[1].set_title("offline errors")
    if evals:
        axes[1].legend()
    fig.tight_layout()
    path = Path(path)
    fig.savefig(path, dpi=90)
    return path


# ----------------------------------------------------------------------------------------------
# CLI


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="rvt-ros train", description="Train RVT from demonstration bags.")
    p.add_argument("--data", nargs="+", required=True, help="bag folders or folders of bags")
    p.add_argument("--config", default="cpu", help="cpu | paper | FILE.yaml (TrainConfig fields)")
    p.add_argument("--out", required=True, help="output folder (checkpoints, logs, resume state)")
    p.add_argument("--heldout", nargs="+", help="held-out bags (default: heldout_fraction of the --data episodes)")
    p.add_argument("--cache-dir", help="npz sample cache (default: OUT/cache)")
    p.add_argument("--resume", action="store_true", help="continue the run in --out from its saved state")
    p.add_argument("--stop-at", type=int, help="stop after this step (state saved), to split a run over sessions")
    p.add_argument("--steps", type=int)
    p.add_argument("--batch-size", type=int, help="global batch size (lr scales with it unless --lr)")
    p.add_argument("--lr", type=float)
    p.add_argument("--warmup-steps", type=int)
    p.add_argument("--seed", type=int)
    p.add_argument("--precision", choices=("auto", *PRECISIONS), help="auto (default): bf16 where the device runs it natively")
    p.add_argument("--cameras", help="comma-separated camera names (default: every camera in the bags)")
    p.add_argument("--log-every", type=int)
    p.add_argument("--eval-every", type=int)
    p.add_argument("--checkpoint-every", type=int)
    p.add_argument("--no-augmentation", action="store_true")
    p.add_argument("--init-from", help="checkpoint folder whose weights start the run (fine-tuning; TrainConfig.init_from)")
    p.add_argument("--first-decision-share", type=float,
                   help="share of each task's draws from first decisions (TrainConfig.first_decision_share); may change on --resume")
    p.add_argument("--task-weight", action="append", metavar="TASK=W",
                   help="sample TASK W times as often as a task not named (TrainConfig.task_weights); repeatable")
    p.add_argument("--device", default="auto", help="auto | cpu | cuda")
    p.add_argument("--threads", type=int, help="torch CPU threads per process")
    return p


def parse_task_weights(items: list[str]) -> dict:
    """["slide_block_to_target=3", ...] -> {"slide_block_to_target": 3.0}; ValueError on a malformed item."""
    out = {}
    for item in items:
        name, _, value = (part.strip() for part in item.partition("="))
        try:
            out[name] = float(value)
        except ValueError:
            name = ""
        if not name:
            raise ValueError(f"--task-weight wants TASK=WEIGHT, got {item!r}")
    return out


def resolve_config(args) -> TrainConfig:
    config = TrainConfig.load(args.config)
    overrides = {k: getattr(args, k) for k in ("steps", "batch_size", "lr", "warmup_steps", "seed", "precision", "log_every",
                                               "eval_every", "checkpoint_every", "first_decision_share", "init_from") if getattr(args, k) is not None}
    if args.task_weight:
        overrides["task_weights"] = {**config.task_weights, **parse_task_weights(args.task_weight)}
    if args.cameras:
        overrides["cameras"] = [c for c in args.cameras.split(",") if c]
    if args.no_augmentation:
        overrides["augmentation"] = AugmentationConfig.none().to_dict()
    return replace(config, **overrides) if overrides else config


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    dist = Distributed.from_env()
    if args.device == "auto":
        device = torch.device(f"cuda:{dist.local_rank}" if torch.cuda.is_available() else "cpu")
    else:
        device = torch.device(f"cuda:{dist.local_rank}" if args.device == "cuda" else args.device)
    if device.type == "cuda":
        torch.cuda.set_device(device)
    if args.threads:
        torch.set_num_threads(args.threads)
    elif dist.enabled and device.type == "cpu":
        torch.set_num_threads(max(1, (os.cpu_count() or 1) // int(os.environ.get("LOCAL_WORLD_SIZE", dist.world_size))))
    out = Path(args.out)
    log = print if dist.main else (lambda *a, **k: None)

    state = None
    if args.resume:
        try:
            state = read_state(out / "state")
        except (FileNotFoundError, ValueError) as e:
            print(f"rvt-ros train: cannot resume: {e}", file=sys.stderr)
            return 2
        saved = TrainConfig.from_dict(state["config"])
        # the saved run defines the training; only how long it runs and what it samples may change
        changes = {k: getattr(args, k) for k in ("steps", "first_decision_share") if getattr(args, k) is not None}
        try:
            config = replace(saved, **changes)
        except ValueError as e:
            print(f"rvt-ros train: bad configuration: {e}", file=sys.stderr)
            return 2
        log(f"resuming {out} at step {state['step']} of {config.steps}"
            + (f", first_decision_share {config.first_decision_share}" if config.first_decision_share else ""))
    else:
        try:
            config = resolve_config(args)
        except (ValueError, TypeError) as e:
            print(f"rvt-ros train: bad configuration: {e}", file=sys.stderr)
            return 2
        if (out / "state" / "state.json").exists():
            print(f"rvt-ros train: {out} already holds a run; use --resume to continue it or choose another --out", file=sys.stderr)
            return 2
        if config.init_from:
            try:  # before the data loads: a missing or broken checkpoint should not cost the cache build
                read_config(config.init_from)
            except CheckpointError as e:
                print(f"rvt-ros train: --init-from: {e}", file=sys.stderr)
                return 2

    cache_dir = Path(args.cache_dir) if args.cache_dir else out / "cache"
    if dist.enabled and not dist.main:
        # rank 0 builds the npz cache first; the others then read it
        dist.init(device)
        torch.distributed.barrier()
    ds, tasks, metas, bag_of = load_data(args.data, config, cache_dir, log=log)
    held_ds = held_tasks = None
    if args.heldout:
        held_ds, held_tasks, _, _ = load_data(args.heldout, config, cache_dir, log=log)
    if dist.enabled and dist.main:
        dist.init(device)
        torch.distributed.barrier()
    if len(ds) == 0:
        print(f"rvt-ros train: no training samples in {args.data}", file=sys.stderr)
        dist.close()
        return 2
    if held_ds is not None:
        train = SampleSet(ds, tasks)
        heldout = SampleSet(held_ds, held_tasks)
        held_bags = [str(b) for b in held_ds.bags]
        train_bags = list(range(len(ds.bags)))
    else:
        train_bags, held = split_heldout(ds.bags, config.heldout_fraction, config.seed)
        if held:
            log(f"held out {len(held)} of {len(ds.bags)} episodes (heldout_fraction {config.heldout_fraction:g}; --heldout names others)")
        else:
            log(f"warning: all {len(ds.bags)} episodes are trained on and no held-out error will be reported "
                f"(fewer than {MIN_EPISODES_TO_HOLD_OUT} episodes, or heldout_fraction 0); --heldout BAG... names held-out bags")
        tr = [i for i in range(len(ds)) if bag_of[i] in set(train_bags)]
        he = [i for i in range(len(ds)) if bag_of[i] in set(held)]
        train = SampleSet(_Subset(ds, tr), [tasks[i] for i in tr])
        heldout = SampleSet(_Subset(ds, he), [tasks[i] for i in he]) if he else None
        held_bags = [str(ds.bags[i]) for i in held]
    cameras = list(config.cameras) if config.cameras else sorted(set.intersection(*[set(m["cameras"]) for m in metas]))
    task_counts = {t: train.tasks.count(t) for t in sorted(set(train.tasks))}
    # the episodes trained on, so that evaluation can refuse their seeds (rvt_ros.learning.evaluate)
    episodes = [{"task": metas[b]["task"], "variation": metas[b]["variation"], "seed": metas[b]["seed"], "bag": ds.bags[b].name}
                for b in train_bags if metas[b]["task"] is not None and metas[b]["seed"] is not None]
    data_info = {"data": [str(p) for p in args.data], "bags": len(ds.bags), "episodes": episodes, "train_samples": len(train),
                 "heldout_samples": len(heldout) if heldout else 0, "heldout_bags": held_bags, "tasks": task_counts,
                 "skipped": ds.skipped}
    log(f"data: {len(train)} training samples over {len(task_counts)} tasks {task_counts}, "
        f"{data_info['heldout_samples']} held-out samples; cameras {cameras}")
    try:
        trainer = Trainer(config, train, heldout, out, device, dist, cameras=cameras, data_info=data_info, log=log)
        if state is None and config.init_from:  # a resumed run has its own weights
            trainer.warm_start(config.init_from)
    except CheckpointError as e:
        print(f"rvt-ros train: {e}", file=sys.stderr)
        dist.close()
        return 2
    if dist.main:
        out.mkdir(parents=True, exist_ok=True)
        (out / "train_config.yaml").write_text(yaml.safe_dump(config.to_dict(), sort_keys=False))
    log(f"model: {config.preset} preset, {trainer.model.num_parameters() / 1e6:.2f} M parameters; batch {config.batch_size} "
        f"over {dist.world_size} process(es), lr {config.learning_rate:.3g}, {config.steps} steps, device {device}, {trainer.precision}")
    if state is not None:
        trainer.restore(state)
        _truncate_log(out / "log.jsonl", trainer.step)
    try:
        trainer.fit(stop_at=args.stop_at)
        if dist.enabled:
            check_replicas(trainer, out)
    finally:
        dist.close()
    if dist.main:
        log(f"step {trainer.step}: checkpoint {out / 'checkpoint'}")
    return 0


class _Subset:
    def __init__(self, data, indices):
        self.data, self.indices = data, list(indices)

    def __len__(self):
        return len(self.indices)

    def __getitem__(self, i):
        return self.data[self.indices[int(i)]]


def _truncate_log(path: Path, step: int) -> None:
    """Drop log rows after `step` (written after the state the run resumes from)."""
    if not path.exists():
        return
    rows = [line for line in path.read_text().splitlines() if line.strip() and json.loads(line)["step"] <= step]
    path.write_text("".join(r + "\n" for r in rows))


def check_replicas(trainer: Trainer, out: Path) -> dict:
    """All ranks: gather every replica's flattened parameters; rank 0 writes replicas.json with the
    largest difference from rank 0's (0.0 when DDP kept them identical) and the per-rank hashes."""
    flat = torch.cat([p.detach().float().cpu().reshape(-1) for p in trainer.model.parameters()])
    gathered = [torch.empty_like(flat) for _ in range(trainer.dist.world_size)]
    if trainer.device.type == "cuda":
        g = [t.to(trainer.device) for t in gathered]
        torch.distributed.all_gather(g, flat.to(trainer.device))
        gathered = [t.cpu() for t in g]
    else:
        torch.distributed.all_gather(gathered, flat)
    result = {
        "world_size": trainer.dist.world_size, "step": trainer.step, "parameters": int(flat.numel()),
        "max_abs_difference": max(float((g - gathered[0]).abs().max()) for g in gathered),
        "sha256": [hashlib.sha256(g.numpy().tobytes()).hexdigest() for g in gathered],
    }
    if trainer.dist.main:
        (out / "replicas.json").write_text(json.dumps(result, indent=1))
        trainer.log(f"replicas: max parameter difference {result['max_abs_difference']:.3g} over {result['world_size']} processes")
    return result


if __name__ == "__main__":
    sys.exit(main())
