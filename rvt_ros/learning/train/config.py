"""TrainConfig: everything a training run is a function of besides the data, its presets
(`cpu`, `paper`) and its YAML form. Units: metres, degrees, steps."""
from __future__ import annotations

from dataclasses import asdict, dataclass, field, fields
from pathlib import Path

import numpy as np
import yaml

from rvt_ros.core.limits import MAX_STEPS
from rvt_ros.core.workspace import Workspace
from rvt_ros.data.augmentation import AugmentationConfig
from rvt_ros.learning.schedule import scaled_lr
from rvt_ros.policy.losses import LossWeights
from rvt_ros.policy.mvt import MVTConfig
from rvt_ros.policy.precision import PRECISION_CHOICES
from rvt_ros.policy.wordings import WordingConfig


@dataclass
class TrainConfig:
    """Everything a training run is a function of, besides the data. Units: metres, degrees, steps."""

    preset: str = "cpu"  # MVT preset ("cpu" | "paper"); `model` overrides its fields
    model: dict = field(default_factory=dict)
    batch_size: int = field(default=8, metadata={"help": "global batch size, over all processes (lr scales with it unless --lr)"})
    lr: float | None = field(default=None, metadata={"help": "learning rate (default: the paper's 2.4e-4 at batch 24, scaled linearly with the batch)"})
    steps: int = field(default=20000, metadata={"help": "optimizer steps in all"})
    warmup_steps: int = field(default=500, metadata={"help": "linear warm-up steps before the cosine"})
    final_lr: float = 0.0
    weight_decay: float = 1e-6  # LAMB's decoupled weight decay (the official RVT's lambda_weight_l2)
    betas: tuple[float, float] = (0.9, 0.999)
    lamb_clamp_value: float | None = 10.0
    grad_clip_norm: float | None = None
    precision: str = field(default="auto", metadata={"choices": PRECISION_CHOICES, "help": "fp32, bf16 (autocast) or auto: bf16 where the device runs it natively"})
    loss_weights: dict = field(default_factory=dict)  # LossWeights fields; unnamed ones take its defaults
    heatmap_sigma_px: float = 1.5
    augmentation: dict = field(default_factory=dict)  # AugmentationConfig fields; unnamed ones take its defaults
    cameras: list | None = None  # None: every camera in the bags
    workspace_center: tuple[float, float, float] = (0.55, 0.0, 0.315)
    workspace_size_m: float = 0.65
    splat_radius_px: int = 1
    max_steps: int = MAX_STEPS  # proprio's episode length (keyframes)
    text_encoder: str | dict = "minilm"  # a name, or make_text_encoder's dict, e.g. {name: minilm, layers: [0, 6]}
    # How a training sample's command is worded (rvt_ros.policy.wordings.WordingConfig fields;
    # unnamed ones take its defaults): a random wording of the command's family per sample.
    wordings: dict = field(default_factory=dict)
    # A user's wordings YAML ({command: [wordings]}) added to the families; a data folder's own
    # wordings.yaml is read as well.
    wordings_file: str | None = field(default=None, metadata={"flag": "--wordings", "metavar": "FILE",
                                                              "help": "YAML of extra wordings per command (docs/training.md)"})
    heldout_fraction: float = 0.1  # of the episodes (bags) when no --heldout data is given (and >= 10 episodes)
    # Share of each task's draws taken from its episodes' first decisions (step 0), the one keyframe
    # that only the command decides (docs/experiments/E004); 0 = uniform.
    first_decision_share: float = field(default=0.0, metadata={"help": "share of each task's draws from first decisions; may change on --resume"})
    # Relative sampling weight of a task, by name; unnamed tasks weigh 1. {} = uniform over tasks.
    task_weights: dict = field(default_factory=dict)
    # A checkpoint folder whose weights start the run (fine-tuning; the optimizer and schedule start
    # fresh); its model, views, text encoder and proprio must be the ones this config builds. None: random.
    init_from: str | None = field(default=None, metadata={"help": "checkpoint folder whose weights start the run (fine-tuning)"})
    seed: int = field(default=0, metadata={"help": "the seed every batch and augmentation is a function of"})
    log_every: int = field(default=10, metadata={"help": "log a training row every this many steps"})
    eval_every: int = field(default=500, metadata={"help": "held-out evaluation every this many steps"})
    eval_samples: int = 64  # at most this many held-out (and training) samples per evaluation
    checkpoint_every: int = field(default=1000, metadata={"help": "intermediate checkpoint every this many steps"})

    def __post_init__(self):
        self.betas = tuple(float(b) for b in self.betas)
        self.workspace_center = tuple(float(c) for c in self.workspace_center)
        if self.precision not in PRECISION_CHOICES:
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
        self.wordings = asdict(WordingConfig(**self.wordings))

    @property
    def learning_rate(self) -> float:
        return float(self.lr) if self.lr is not None else scaled_lr(self.batch_size)

    @property
    def augmentation_config(self) -> AugmentationConfig:
        return AugmentationConfig(**self.augmentation)

    @property
    def wording_config(self) -> WordingConfig:
        return WordingConfig(**self.wordings)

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
