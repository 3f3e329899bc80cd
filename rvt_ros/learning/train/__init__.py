"""`rvt-ros train`: train RVT (MVT) from demonstration bags.

    rvt-ros train --data bags/ [more/...] --config cpu|paper|FILE.yaml --out runs/cpu         [--steps N] [--batch-size B] [--lr LR] [--seed S] [--heldout DIR...] [--resume] [--stop-at STEP]
        [--init-from CHECKPOINT]   # fine-tune: start from a checkpoint's weights (fresh optimizer and schedule)
    torchrun --nproc_per_node 4 -m rvt_ros.learning.train --data ... --config paper --out runs/paper

What a step does (paper section 3, "Training"):
    sample a global batch, uniform over tasks or by task_weights (then uniform over a task's keyframes) -> this rank's shard
    -> SE(3) augmentation of cloud + action (rvt_ros.data.augmentation) -> OrthoRenderer.render_batch
    -> each sample's command in a wording drawn from its family (rvt_ros.policy.wordings; TrainConfig.wordings, --wordings FILE)
    -> MVT -> the paper's losses (rvt_ros.policy.losses) -> LAMB step, lr = warm-up + cosine schedule.
The batch of step k and its augmentation are a pure function of (seed, k), the same for any number of
processes, so a resumed or re-run training sees exactly the same data.

Config: `cpu` / `paper` presets (TrainConfig.preset) or a YAML file with TrainConfig fields, e.g.
    preset: cpu          # start from this preset; the keys below override it
    batch_size: 16       # global batch (all processes); lr defaults to 2.4e-4 * batch_size / 24
    steps: 20000
    model: {attention_dim: 256}       # MVTConfig overrides
    augmentation: {yaw_deg: 30}       # AugmentationConfig overrides
    wordings: {mode: canonical}       # WordingConfig overrides (canonical: the bags' own words only)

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

The package, by concern: `config` (TrainConfig), `samples` (bags -> samples, the held-out split,
the task-balanced sampler), `state` (resume state), `distributed` (torchrun), `trainer` (the
loop, evaluation, checkpoints, logs), `cli` (`rvt-ros train`).
"""
from rvt_ros.learning.train.cli import build_parser, main, parse_task_weights, resolve_config
from rvt_ros.learning.train.config import TrainConfig
from rvt_ros.learning.train.samples import MIN_EPISODES_TO_HOLD_OUT, Batch, SampleSet, TaskBalancedSampler, held_orientations, load_data, split_heldout, wording_families
from rvt_ros.learning.train.state import read_state, save_state
from rvt_ros.learning.train.trainer import Trainer

__all__ = [
    "MIN_EPISODES_TO_HOLD_OUT", "Batch", "SampleSet", "TaskBalancedSampler", "TrainConfig", "Trainer", "build_parser",
    "held_orientations", "load_data", "main", "parse_task_weights", "read_state", "resolve_config", "save_state", "split_heldout",
    "wording_families",
]
