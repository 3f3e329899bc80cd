"""`rvt-ros train`: the command line (rvt_ros.learning.train describes it), data loading and the
held-out split, the run, the replicas check under torchrun."""
from __future__ import annotations

import argparse
import hashlib
import json
import os
import sys
from dataclasses import replace
from pathlib import Path

import torch
import yaml

from rvt_ros.core import seeds as seed_registry
from rvt_ros.core.arguments import add_arguments
from rvt_ros.data.augmentation import AugmentationConfig
from rvt_ros.learning.train.config import TrainConfig
from rvt_ros.learning.train.distributed import Distributed
from rvt_ros.learning.train.samples import MIN_EPISODES_TO_HOLD_OUT, SampleSet, Subset, load_data, scene_facts, split_heldout, wording_families
from rvt_ros.learning.train.state import read_state, truncate_log
from rvt_ros.learning.train.trainer import Trainer
from rvt_ros.policy.checkpoint import CheckpointError, read_config

#: The TrainConfig fields a flag may override (over --config's preset or file; rvt_ros.core.arguments).
OVERRIDES = ("steps", "batch_size", "lr", "warmup_steps", "seed", "precision", "log_every", "eval_every", "checkpoint_every",
             "first_decision_share", "init_from", "wordings_file")


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="rvt-ros train", description="Train RVT from demonstration bags.")
    p.add_argument("--data", nargs="+", required=True, help="bag folders or folders of bags")
    p.add_argument("--config", default="cpu", help="cpu | paper | FILE.yaml (TrainConfig fields)")
    p.add_argument("--out", required=True, help="output folder (checkpoints, logs, resume state)")
    p.add_argument("--heldout", nargs="+", help="held-out bags (default: heldout_fraction of the --data episodes)")
    p.add_argument("--cache-dir", help="npz sample cache (default: OUT/cache)")
    p.add_argument("--resume", action="store_true", help="continue the run in --out from its saved state")
    p.add_argument("--stop-at", type=int, help="stop after this step (state saved), to split a run over sessions")
    p.add_argument("--cameras", help="comma-separated camera names (default: every camera in the bags)")
    p.add_argument("--no-augmentation", action="store_true")
    add_arguments(p, TrainConfig, only=OVERRIDES, overrides=True)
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
    overrides = {k: getattr(args, k) for k in OVERRIDES if hasattr(args, k)}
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
        changes = {k: getattr(args, k) for k in ("steps", "first_decision_share") if hasattr(args, k)}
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
    held_metas: list[dict] = []
    if args.heldout:
        held_ds, held_tasks, held_metas, _ = load_data(args.heldout, config, cache_dir, log=log)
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
        train = SampleSet(Subset(ds, tr), [tasks[i] for i in tr])
        heldout = SampleSet(Subset(ds, he), [tasks[i] for i in he]) if he else None
        held_bags = [str(ds.bags[i]) for i in held]
        held_metas = [metas[i] for i in held]
    train_seeds = [metas[b]["seed"] for b in train_bags if metas[b]["seed"] is not None]
    held_seeds = [m["seed"] for m in held_metas if m["seed"] is not None]
    in_test = sorted(s for s in train_seeds + held_seeds if s in seed_registry.TEST)
    if in_test:  # a held-out error is a tuning signal too
        print(f"rvt-ros train: {len(in_test)} training or held-out episodes have seeds in the {seed_registry.TEST} range "
              f"(e.g. {in_test[:3]}): test scenes are never trained or tuned on; use train-range bags and validation-range "
              "held-out bags (rvt_ros.core.seeds)", file=sys.stderr)
        dist.close()
        return 2
    cameras = list(config.cameras) if config.cameras else sorted(set.intersection(*[set(m["cameras"]) for m in metas]))
    task_counts = {t: train.tasks.count(t) for t in sorted(set(train.tasks))}
    # the episodes trained on, so that evaluation can refuse their seeds (rvt_ros.learning.evaluate)
    episodes = [{"task": metas[b]["task"], "variation": metas[b]["variation"], "seed": metas[b]["seed"], "bag": ds.bags[b].name}
                for b in train_bags if metas[b]["task"] is not None and metas[b]["seed"] is not None]
    data_info = {"data": [str(p) for p in args.data], "bags": len(ds.bags), "episodes": episodes, "train_samples": len(train),
                 "heldout_samples": len(heldout) if heldout else 0, "heldout_bags": held_bags, "tasks": task_counts,
                 "skipped": ds.skipped,
                 "seed_ranges": {"train": seed_registry.ranges_of(train_seeds), "heldout": seed_registry.ranges_of(held_seeds)}}
    log(f"data: {len(train)} training samples over {len(task_counts)} tasks {task_counts}, "
        f"{data_info['heldout_samples']} held-out samples; cameras {cameras}")
    try:
        train_metas = [metas[b] for b in train_bags]
        families = wording_families(train_metas, config, args.data, log=log)
        trainer = Trainer(config, train, heldout, out, device, dist, cameras=cameras, data_info=data_info, families=families,
                          scene_facts=scene_facts(train_metas, families), log=log)
        if state is None and config.init_from:  # a resumed run has its own weights
            trainer.warm_start(config.init_from)
    except (CheckpointError, ValueError) as e:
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
        truncate_log(out / "log.jsonl", trainer.step)
    try:
        trainer.fit(stop_at=args.stop_at)
        if dist.enabled:
            check_replicas(trainer, out)
    finally:
        dist.close()
    if dist.main:
        log(f"step {trainer.step}: checkpoint {out / 'checkpoint'}")
    return 0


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
