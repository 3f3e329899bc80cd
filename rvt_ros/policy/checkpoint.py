"""Checkpoints: a folder with safetensors weights and a JSON config of everything preprocessing needs.

    <folder>/model.safetensors   MVT state dict (loaded with safetensors only: no pickle)
    <folder>/config.json         {
        "format": "rvt_ros.checkpoint",
        "model": {"preset": "cpu" | "paper" | null, "config": MVTConfig fields},
        "renderer": OrthoRenderer.to_config()  (workspace cube, image size, splat, views, channels),
        "cameras": [camera names or dicts, as the data was recorded],
        "text_encoder": TextEncoder.to_config(),
        "proprio": ProprioSpec.to_config(),
        "max_steps": int,
        "inference": {"test_time_shifts": K, "precision": "fp32" | "bf16" | "auto"}  (optional;
                     the settings the model was evaluated with. test_time_shifts, default 1: copies
                     of the scene per decision, policy.shift_ensemble; precision, default "fp32":
                     "auto" is bf16 where the hardware runs it natively, policy.precision),
        "training": {...}  (free-form metadata: step, losses, data set)
    }

Nodes and tools read these from the checkpoint; they are never duplicated in node parameters.
Anything missing or inconsistent is a CheckpointError that says what and where.
"""
from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path

import torch
from safetensors import SafetensorError
from safetensors.torch import load_file, save_file

from rvt_ros.perception.render import OrthoRenderer, config_differences
from rvt_ros.policy.mvt import MVT, MVTConfig
from rvt_ros.policy.precision import PRECISION_CHOICES
from rvt_ros.policy.proprio import ProprioSpec

FORMAT = "rvt_ros.checkpoint"
WEIGHTS_FILE = "model.safetensors"
CONFIG_FILE = "config.json"
REQUIRED_KEYS = ("format", "model", "renderer", "cameras", "text_encoder", "proprio", "max_steps")


class CheckpointError(RuntimeError):
    """A checkpoint that is missing, malformed, or does not match the model/renderer it is used with."""


@dataclass
class Checkpoint:
    model: MVT
    config: dict  # the full config.json
    model_config: MVTConfig
    proprio: ProprioSpec
    path: Path | None = None
    metadata: dict = field(default_factory=dict)

    @property
    def renderer_config(self) -> dict:
        return self.config["renderer"]

    @property
    def text_encoder_config(self) -> dict:
        return self.config["text_encoder"]

    @property
    def cameras(self) -> list:
        return self.config["cameras"]

    @property
    def max_steps(self) -> int:
        return int(self.config["max_steps"])

    @property
    def test_time_shifts(self) -> int:
        return test_time_shifts(self.config)

    @property
    def precision(self) -> str:
        return inference_precision(self.config)

    def make_renderer(self):
        return OrthoRenderer.from_config(self.renderer_config)

    def views_config_differences(self, renderer_config: dict) -> list[str]:
        """Differences between views rendered with renderer_config and what this model was trained on
        ([] = compatible). The policy refuses views with differences."""
        return config_differences(self.renderer_config, renderer_config)


def camera_names(config: dict) -> tuple[str, ...]:
    """The cameras a checkpoint config lists, by name (entries are names or {"name": ...} dicts); () if none."""
    return tuple(c["name"] if isinstance(c, dict) else str(c) for c in config.get("cameras") or [])


def test_time_shifts(config: dict) -> int:
    """The copies of the scene a checkpoint config says to decide from (1 without an inference section;
    read_config has checked it is a positive integer)."""
    return (config.get("inference") or {}).get("test_time_shifts", 1)


def inference_precision(config: dict) -> str:
    """The precision a checkpoint config says to decide in: "fp32" (also without an inference section),
    "bf16", or "auto" (policy.precision.resolve_precision picks per device)."""
    return (config.get("inference") or {}).get("precision", "fp32")


def consistency_errors(config: dict) -> list[str]:
    """Cross-checks between the parts of a checkpoint config; [] = consistent."""
    errors = [f"missing key {k!r}" for k in REQUIRED_KEYS if k not in config]
    if errors:
        return errors
    if config["format"] != FORMAT:
        errors.append(f"format is {config['format']!r}, expected {FORMAT!r}")
    try:
        model = MVTConfig.from_dict(config["model"]["config"])
        proprio = ProprioSpec.from_config(config["proprio"])
    except (KeyError, TypeError, ValueError) as e:
        return errors + [f"invalid model or proprio config: {type(e).__name__}: {e}"]
    renderer, text = config["renderer"], config["text_encoder"]
    try:
        if int(renderer["image_size"]) != model.image_size:
            errors.append(f"renderer image_size {renderer['image_size']} != model image_size {model.image_size}")
        if len(renderer["views"]) != model.num_views:
            errors.append(f"renderer has {len(renderer['views'])} views, model expects {model.num_views}")
        ws = renderer["workspace"]
        if any(abs(float(a) - b) > 1e-9 for a, b in zip(ws["center"], model.workspace_center)) or abs(float(ws["size"]) - model.workspace_size_m) > 1e-9:
            errors.append(f"renderer workspace {ws} != model workspace center {list(model.workspace_center)} size {model.workspace_size_m}")
    except (KeyError, TypeError) as e:
        errors.append(f"invalid renderer config: {type(e).__name__}: {e}")
    if int(text.get("token_dim", -1)) != model.lang_dim:
        errors.append(f"text encoder token_dim {text.get('token_dim')} != model lang_dim {model.lang_dim}")
    if int(text.get("max_tokens", -1)) != model.lang_len:
        errors.append(f"text encoder max_tokens {text.get('max_tokens')} != model lang_len {model.lang_len}")
    if proprio.dim != model.proprio_dim:
        errors.append(f"proprio has {proprio.dim} values, model expects {model.proprio_dim}")
    if int(config["max_steps"]) != proprio.max_steps:
        errors.append(f"max_steps {config['max_steps']} != proprio max_steps {proprio.max_steps}")
    shifts = test_time_shifts(config)
    if not isinstance(shifts, int) or isinstance(shifts, bool) or shifts < 1:
        errors.append(f"inference test_time_shifts must be a positive integer, got {shifts!r}")
    precision = inference_precision(config)
    if precision not in PRECISION_CHOICES:
        errors.append(f"inference precision must be one of {', '.join(PRECISION_CHOICES)}, got {precision!r}")
    return errors


def make_config(
    model_config: MVTConfig,
    renderer_config: dict,
    text_encoder_config: dict,
    proprio: ProprioSpec,
    cameras: list,
    preset: str | None = None,
    training: dict | None = None,
) -> dict:
    return {
        "format": FORMAT,
        "model": {"preset": preset, "config": model_config.to_dict()},
        "renderer": renderer_config,
        "cameras": list(cameras),
        "text_encoder": dict(text_encoder_config),
        "proprio": proprio.to_config(),
        "max_steps": proprio.max_steps,
        "training": dict(training or {}),
    }


def save_checkpoint(path, model: MVT, config: dict) -> Path:
    """Write model weights and config (from make_config) into folder `path`; returns the folder."""
    errors = consistency_errors(config)
    if MVTConfig.from_dict(config["model"]["config"]) != model.config:
        errors.append("config's model section does not describe this model")
    if errors:
        raise CheckpointError("refusing to save an inconsistent checkpoint: " + "; ".join(errors))
    folder = Path(path)
    folder.mkdir(parents=True, exist_ok=True)
    state = {k: v.detach().cpu().contiguous() for k, v in model.state_dict().items()}
    tmp_weights, tmp_config = folder / (WEIGHTS_FILE + ".tmp"), folder / (CONFIG_FILE + ".tmp")
    save_file(state, str(tmp_weights), metadata={"format": FORMAT})
    tmp_config.write_text(json.dumps(config, indent=2))
    tmp_weights.replace(folder / WEIGHTS_FILE)  # a reader never sees half a checkpoint
    tmp_config.replace(folder / CONFIG_FILE)
    return folder


def read_config(path) -> dict:
    folder = Path(path)
    config_path = folder / CONFIG_FILE
    if not folder.is_dir():
        raise CheckpointError(f"checkpoint folder {folder} does not exist")
    if not config_path.is_file():
        raise CheckpointError(f"checkpoint {folder} has no {CONFIG_FILE}")
    try:
        config = json.loads(config_path.read_text())
    except json.JSONDecodeError as e:
        raise CheckpointError(f"{config_path} is not valid JSON: {e}") from None
    if not isinstance(config, dict):
        raise CheckpointError(f"{config_path} must hold a JSON object")
    errors = consistency_errors(config)
    if errors:
        raise CheckpointError(f"checkpoint {folder} is inconsistent: " + "; ".join(errors))
    return config


def load_checkpoint(path, device: str | torch.device = "cpu") -> Checkpoint:
    """Read a checkpoint folder -> Checkpoint with the model in eval mode on `device`."""
    folder = Path(path)
    config = read_config(folder)
    weights_path = folder / WEIGHTS_FILE
    if not weights_path.is_file():
        raise CheckpointError(f"checkpoint {folder} has no {WEIGHTS_FILE}")
    try:
        state = load_file(str(weights_path), device="cpu")
    except (SafetensorError, OSError, ValueError) as e:
        raise CheckpointError(f"cannot read {weights_path}: {e}") from None
    model_config = MVTConfig.from_dict(config["model"]["config"])
    model = MVT(model_config)
    expected = model.state_dict()
    missing = sorted(set(expected) - set(state))
    unexpected = sorted(set(state) - set(expected))
    wrong_shape = [f"{k} {tuple(state[k].shape)} != {tuple(v.shape)}" for k, v in expected.items() if k in state and state[k].shape != v.shape]
    if missing or unexpected or wrong_shape:
        raise CheckpointError(
            f"weights in {weights_path} do not match the model in its config.json: "
            f"missing {missing[:5]}{'...' if len(missing) > 5 else ''}, unexpected {unexpected[:5]}"
            f"{'...' if len(unexpected) > 5 else ''}, wrong shapes {wrong_shape[:5]}"
        )
    model.load_state_dict(state)
    model.to(device).eval()
    return Checkpoint(model, config, model_config, ProprioSpec.from_config(config["proprio"]), folder, config.get("training", {}))
