"""The training loop: augment, render, MVT, the paper's losses, a LAMB step on the warm-up +
cosine schedule; evaluation on held-out samples, checkpoints, logs and the loss-curve figure."""
from __future__ import annotations

import json
import sys
import time
from collections import OrderedDict
from pathlib import Path

import numpy as np
import torch
from matplotlib.figure import Figure
from torch.nn.parallel import DistributedDataParallel
from torch.profiler import record_function
from tqdm import tqdm

from rvt_ros.data.augmentation import augment, label
from rvt_ros.learning.lamb import Lamb
from rvt_ros.learning.metrics import evaluate
from rvt_ros.learning.schedule import WarmupCosine
from rvt_ros.learning.step import optimizer_step
from rvt_ros.learning.train.config import TrainConfig
from rvt_ros.learning.train.distributed import Distributed
from rvt_ros.learning.train.samples import Batch, SampleSet, TaskBalancedSampler, held_orientations, language_record
from rvt_ros.learning.train.state import save_state
from rvt_ros.perception.render import OrthoRenderer
from rvt_ros.policy.checkpoint import CheckpointError, load_checkpoint, make_config, save_checkpoint
from rvt_ros.policy.losses import LossWeights, make_targets
from rvt_ros.policy.mvt import MVT, MVTConfig
from rvt_ros.policy.precision import native_bf16, resolve_precision
from rvt_ros.policy.proprio import ProprioSpec
from rvt_ros.policy.text import make_text_encoder
from rvt_ros.policy.wordings import WordingFamilies

LANGUAGE_CACHE = 1024  # encoded wordings kept (77 x 384 floats each)


class Trainer:
    """Model, optimizer, schedule and batch making for one process.

    train: SampleSet of training samples; heldout: SampleSet or None; out: output folder (None: no files);
    device: torch device; dist: Distributed. `fit()` runs the loop; `make_batch` / `train_step` are the
    pieces (tests, benchmarks)."""

    def __init__(self, config: TrainConfig, train: SampleSet, heldout: SampleSet | None = None, out=None,
                 device: str | torch.device = "cpu", dist: Distributed | None = None, text_encoder=None,
                 cameras: list | None = None, data_info: dict | None = None, families: WordingFamilies | None = None,
                 scene_facts: dict | None = None, log=print):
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
        # the words each training sample gets (rvt_ros.policy.wordings); none given: the bags' own
        self.families = families if families is not None else WordingFamilies(config=config.wording_config)
        self.scene_facts = dict(scene_facts or {})
        self._language_record: dict | None = None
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
        self._language: OrderedDict[str, tuple[torch.Tensor, torch.Tensor]] = OrderedDict()  # LRU: wordings are many

    def warm_start(self, path) -> None:
        """Load checkpoint `path`'s weights into the model, after checking it is the model this run
        trains (CheckpointError says what differs). The optimizer and schedule are untouched."""
        ckpt = load_checkpoint(path)
        ours = self.model_config.to_dict()
        theirs = ckpt.model_config.to_dict()
        diffs = [f"model.{k}: checkpoint {theirs[k]!r}, this run {ours[k]!r}" for k in ours if theirs.get(k) != ours[k]]
        diffs += ckpt.views_config_differences(self.renderer.to_config())
        ours_text = self.text_encoder.to_config()
        # A run may add the sentence token to a checkpoint trained without it: the token takes the last
        # language position, which that checkpoint only ever saw as padding.
        adds_sentence = ours_text.get("sentence_token", False) and not ckpt.text_encoder_config.get("sentence_token", False)
        theirs_text = {**ckpt.text_encoder_config, "sentence_token": True} if adds_sentence else ckpt.text_encoder_config
        if theirs_text != ours_text:
            diffs.append(f"text encoder: checkpoint {ckpt.text_encoder_config}, this run {ours_text}")
        if ckpt.proprio != self.proprio:
            diffs.append(f"proprio: checkpoint {ckpt.proprio.to_config()}, this run {self.proprio.to_config()}")
        if diffs:
            raise CheckpointError(f"cannot start from {path}: it is not the model this config trains: " + "; ".join(diffs))
        self.model.load_state_dict(ckpt.model.state_dict())
        self.inference = ckpt.config.get("inference")
        if adds_sentence:
            self.log("the text encoder's sentence token is new to these weights: it starts in the checkpoint's last language position")
        self.log(f"weights from {path} (step {ckpt.metadata.get('step', '?')} of its run)"
                 + (f"; its inference settings {self.inference} go into this run's checkpoints" if self.inference else ""))

    # ---------------------------------------------------------------- batches
    def language(self, commands) -> tuple[torch.Tensor, torch.Tensor]:
        missing = list(dict.fromkeys(c for c in commands if c not in self._language))
        for c, e in zip(missing, self.text_encoder.encode_many(missing)):  # one encoder pass for the new wordings
            self._language[c] = (e.tokens, e.mask)
        for c in commands:
            self._language.move_to_end(c)
        while len(self._language) > LANGUAGE_CACHE:
            self._language.popitem(last=False)
        return (torch.stack([self._language[c][0] for c in commands]).to(self.device),
                torch.stack([self._language[c][1] for c in commands]).to(self.device))

    def make_batch(self, samples, indices, step: int | None = None, positions=None, augmentation: bool = True) -> Batch:
        """samples[i] for i in indices -> Batch. With augmentation, sample j of the global batch of `step`
        (positions[j]: its place in the global batch) is augmented with rng (seed, step, position)."""
        indices = np.asarray(indices, dtype=np.int64)
        positions = np.arange(len(indices)) if positions is None else np.asarray(positions)
        # the labelled parts are what `rvt-ros bench train` profiles (torch.profiler; free when none runs)
        with record_function("samples"):
            items = [samples[i] for i in indices]
            helds = [held_orientations(samples, i) if self.augmentation.follow_held_yaw else [] for i in indices]
            # the clouds go to the device first, so the augmentation's transform runs there
            points = [torch.as_tensor(s.points, dtype=torch.float32).to(self.device) for s in items]
            colors = [torch.as_tensor(s.colors, dtype=torch.float32, device=self.device) for s in items]
        with record_function("augment"):
            pos, quat = [], []
            for k, (j, s, held) in enumerate(zip(positions, items, helds)):
                if augmentation and self.augmentation.enabled:
                    rng = np.random.default_rng([self.config.seed, int(step), int(j), 1])
                    a = augment(points[k], s.position, s.quaternion, self.workspace, rng, self.augmentation, held)
                    points[k] = a.points
                    pos.append(a.position)
                    quat.append(a.quaternion)
                else:
                    pos.append(np.asarray(s.position, dtype=float))
                    quat.append(label(s.quaternion, 0.0, held, self.augmentation))
        with record_function("render"):
            views = self.renderer.render_batch(points, colors)
        with record_function("targets"):
            pos, quat = np.stack(pos), np.stack(quat)
            gripper = np.array([bool(s.gripper_open) for s in items])
            ignore = np.array([bool(s.ignore_collisions) for s in items])
            targets = make_targets(self.renderer, torch.as_tensor(pos, dtype=torch.float32), quat, torch.as_tensor(gripper),
                                   torch.as_tensor(ignore), sigma_px=self.config.heatmap_sigma_px)
            targets = {k: v.to(self.device) for k, v in targets.items()}
        with record_function("language"):
            if augmentation:  # each sample its own wording of its command, a function of (seed, step, position)
                commands = [self.families.draw(s.command, np.random.default_rng([self.config.seed, int(step), int(j), 2]))
                            for j, s in zip(positions, items)]
            else:
                commands = [s.command for s in items]
            lang, mask = self.language(commands)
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
        losses, grad_norm = optimizer_step(self.model, self.optimizer, batch.views, batch.proprio, batch.lang, batch.lang_mask, batch.targets,
                                           self.loss_weights, self.precision, self.config.grad_clip_norm, forward=self.ddp)
        self.step += 1
        with record_function("log"):
            names = list(losses)
            values = torch.stack([losses[k].float() for k in names])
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
        config["language"] = self.language_record()
        return config

    def language_record(self) -> dict:
        """What the checkpoint was trained to follow, for rvt_ros.policy.grounding: per task, its
        commands with examples of their wordings, and what its scenes hold."""
        if self._language_record is None:
            task_of = {}
            for i in range(len(self.train)):
                task_of.setdefault(self.train[i].command, self.train.tasks[i])
            self._language_record = language_record(task_of, self.families, self.scene_facts)
        return self._language_record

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
