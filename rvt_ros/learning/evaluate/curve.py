"""--curve: every intermediate checkpoint of a training run, evaluated once -> curve.json and
curve.png (success against training samples seen)."""
from __future__ import annotations

import json
from dataclasses import asdict
from pathlib import Path

import numpy as np
from matplotlib.figure import Figure

from rvt_ros.learning.evaluate.config import EvalConfig
from rvt_ros.learning.evaluate.episodes import resolve_inference
from rvt_ros.learning.evaluate.run import evaluate
from rvt_ros.policy.checkpoint import read_config


def run_checkpoints(run_dir) -> list[Path]:
    """The intermediate checkpoints of a training run, by step (RUN_DIR/checkpoints/step_*)."""
    run_dir = Path(run_dir)
    found = sorted(p for p in (run_dir / "checkpoints").glob("step_*") if (p / "config.json").exists())
    if not found and (run_dir / "checkpoint" / "config.json").exists():
        found = [run_dir / "checkpoint"]
    return found


#: EvalConfig fields that do not decide the policy's outcomes: where they ran and what they are
#: compared with (the checkpoint is compared after resolving symlinks). Every other field must match,
#: so a field added later counts until it is listed here.
_NOT_OUTCOME_FIELDS = ("checkpoint", "baselines", "out", "compare", "ros_timeout_s", "workers")
#: How an evaluation ran before its summary recorded these fields.
_RAN_BEFORE_THE_FIELD = {"test_time_shifts": 1}


def finished_evaluation(config: EvalConfig) -> dict | None:
    """The summary in config.out/eval.json if it evaluated the same checkpoint (after symlinks) on the
    same scenes in the same way, else None; so that an interrupted or extended curve resumes."""
    path = Path(config.out) / "eval.json"
    if not path.exists() or config.checkpoint is None:
        return None
    try:
        summary = json.loads(path.read_text())
        done = summary["config"]
    except (ValueError, KeyError):
        return None
    if done.get("checkpoint") is None or Path(done["checkpoint"]).resolve() != Path(config.checkpoint).resolve():
        return None

    mine = asdict(resolve_inference(config, read_config(config.checkpoint)))
    return summary if all(done.get(k, _RAN_BEFORE_THE_FIELD.get(k)) == v for k, v in mine.items() if k not in _NOT_OUTCOME_FIELDS) else None


def curve(config: EvalConfig, run_dir, log=print, progress: bool = True) -> dict:
    """Evaluate every intermediate checkpoint of run_dir with `config` -> curve.json + curve.png in config.out.
    A checkpoint whose evaluation is already in config.out/<step_*> (finished_evaluation) is not run again."""
    ckpts = run_checkpoints(run_dir)
    if not ckpts:
        raise FileNotFoundError(f"{run_dir}: no checkpoints/step_* (nor checkpoint/)")
    out = Path(config.out)
    points = []
    for k, ck in enumerate(ckpts):
        meta = json.loads((ck / "config.json").read_text()).get("training") or {}
        sub = EvalConfig(**{**asdict(config), "checkpoint": str(ck), "out": str(out / ck.name)})
        # the baselines do not depend on the checkpoint: run them once, reuse them after
        sub.baselines = config.baselines if k == 0 or config.baselines != "run" else str(out / ckpts[0].name / "baselines.json")
        log(f"curve: {ck} (step {meta.get('step')}, {meta.get('samples_seen')} samples)")
        s = finished_evaluation(sub)
        if s is None:
            s = evaluate(sub, log=log, progress=progress)
        else:
            log(f"curve: {Path(sub.out) / 'eval.json'} already evaluates these scenes with {ck.name}: reused")
        mean = next(r for r in s["rows"] if r["task"] == "mean") if len(config.tasks) > 1 else s["rows"][0]
        points.append({"checkpoint": str(ck), "step": meta.get("step"), "samples_seen": meta.get("samples_seen"),
                       "success": mean["success"], "std": mean["std"], "expert": mean.get("expert"), "replay": mean.get("replay"),
                       "per_task": {r["task"]: r["success"] for r in s["rows"] if r["task"] != "mean"}})
    xs = [p["samples_seen"] if p["samples_seen"] is not None else p["step"] or 0 for p in points]
    fig = Figure(figsize=(6, 4))
    ax = fig.subplots()
    ax.errorbar(xs, [100 * p["success"] for p in points], yerr=[100 * (p["std"] or 0) for p in points], marker="o", label="policy (mean over tasks)")
    for key, color, label in (("expert", "tab:green", "scripted expert"), ("replay", "tab:gray", "replay baseline")):
        vals = [p[key] for p in points if p.get(key) is not None]
        if vals:
            ax.axhline(100 * float(np.mean(vals)), color=color, linestyle="--", label=label)
    ax.set_xlabel("training samples seen")
    ax.set_ylabel("success (%)")
    ax.set_ylim(0, 105)
    ax.set_title(f"success vs training samples: {Path(run_dir).name}")
    ax.legend(fontsize=8)
    fig.tight_layout()
    out.mkdir(parents=True, exist_ok=True)
    fig.savefig(out / "curve.png", dpi=90)
    result = {"run": str(run_dir), "points": points, "config": asdict(config)}
    (out / "curve.json").write_text(json.dumps(result, indent=2, default=str))
    return result
