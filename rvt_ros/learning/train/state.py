"""Resume state: model and optimizer tensors as safetensors, everything else as JSON (no pickle);
and the log rows a resumed run drops."""
from __future__ import annotations

import json
import shutil
from pathlib import Path

import torch
from safetensors.torch import load_file, save_file

from rvt_ros.learning.train.config import TrainConfig
from rvt_ros.policy.mvt import MVT

STATE_FORMAT = "rvt_ros.train_state"
STATE_VERSION = 1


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


def truncate_log(path: Path, step: int) -> None:
    """Drop log rows after `step` (written after the state the run resumes from)."""
    if not path.exists():
        return
    rows = [line for line in path.read_text().splitlines() if line.strip() and json.loads(line)["step"] <= step]
    path.write_text("".join(r + "\n" for r in rows))
