"""`make gpu-check` (`python -m rvt_ros.benchmarks.gpu`): the GPU path, checked and timed on synthetic data.

It needs torch, numpy and this source tree, nothing else (the GPU machines we borrow have a CUDA
PyTorch and no package registry): the scenes are synthetic tabletop clouds with a known target (the
top of a box), the language random tokens of the model's shape.

Checks, the GPU against the CPU in fp32 (TF32 off, so fp32 means fp32), each a row with its largest
difference and tolerance:
- the renderer: one cloud, the share of pixels (of every view) whose channels differ;
- the paper preset's forward in fp32 and in bf16 autocast (differences relative to each output's
  largest magnitude), and its fp32 gradients (relative to each parameter's largest gradient);
- decoding (heatmaps -> world point) of the same logits (the search runs on the CPU by design: the
  hand-over from the device is what is checked);
- one training step (augmentation, rendering, targets, forward, losses, backward, LAMB) in fp32.
Measures, with torch.cuda.synchronize() around every timed region (TF32 still off: fp32 timings are fp32):
- decisions per second at batch 1 (render + forward + decode): the paper preset in fp32 and bf16,
  and the shipped model (its config.json, random weights: the speed does not depend on them) with
  1 and 5 shifted copies of the scene;
- training, paper preset, batch 24, bf16, augmentation and rendering on the GPU: samples/s and peak
  GPU memory.
Prints the tables and writes <out>/gpu.json; exits 1 without a CUDA device or when a check fails.

    python -m rvt_ros.benchmarks.gpu [--out bench_output] [--self-test]

--self-test runs the same code on the CPU with a tiny model (`make test` does, so it never rots); its
numbers are not measurements of anything.
"""
from __future__ import annotations

import argparse
import copy
import json
import statistics
import sys
import time
from dataclasses import replace
from pathlib import Path

import numpy as np
import torch

from rvt_ros.core.workspace import Workspace
from rvt_ros.data.augmentation import AugmentationConfig, transform_points
from rvt_ros.learning.lamb import Lamb
from rvt_ros.learning.step import optimizer_step
from rvt_ros.perception.render import OrthoRenderer
from rvt_ros.policy.decode import heatmaps_to_point
from rvt_ros.policy.losses import gaussian_heatmap_targets, rvt_losses
from rvt_ros.policy.mvt import MVT, MVTConfig
from rvt_ros.policy.shift_ensemble import combine, shift_pattern, shifted_copies
from rvt_ros.policy.shipped import default_checkpoint
from rvt_ros.report import print_table, write_json

#: Tolerances of the checks. fp32 on another device differs only by the order of its sums; bf16
#: keeps 8 bits of mantissa, about 0.4 % per rounding, through every layer.
RENDER_TOL = 1e-6  # a pixel differs when a channel differs by more (m, colour units)
RENDER_PIXELS = 1e-3  # share of pixels that may differ: a point on a pixel border may round the other way
FORWARD_FP32_REL = 1e-4
FORWARD_BF16_REL = 5e-2
GRADIENT_FP32_REL = 1e-3
DECODE_TOL_M = 1e-5
STEP_FP32_REL = 1e-4

#: Targets on an H100-class GPU (the issue's; the paper reports 11.6 decisions/s on an RTX 3090).
TARGET_DECISIONS_PER_S = 30.0
TARGET_TRAIN_SAMPLES_PER_S = 200.0


# ---------------------------------------------------------------------------------------------
# Synthetic data


def synthetic_scene(workspace: Workspace, points: int, generator: torch.Generator, device) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """A table plane and one box in the workspace cube -> points (N, 3) m, colors (N, 3), target (3,):
    the centre of the box's top face."""
    lower = torch.tensor(workspace.lower, dtype=torch.float32)
    size = workspace.size
    u = lambda *shape: torch.rand(*shape, generator=generator)  # noqa: E731
    n_box = points // 4
    table = lower + u(points - n_box, 3) * torch.tensor([size, size, 0.0])
    table[:, 2] = lower[2] + 0.1 * size
    half = torch.tensor([0.05, 0.05, 0.075]) * size
    box_centre = lower + torch.tensor([0.3 + 0.4 * float(u(1)), 0.3 + 0.4 * float(u(1)), 0.1 + 0.075]) * size
    box = box_centre + (u(n_box, 3) * 2 - 1) * half
    colors = torch.cat([torch.full((points - n_box, 3), 0.5), u(1, 3).expand(n_box, 3)])
    target = box_centre + torch.tensor([0.0, 0.0, float(half[2])])
    return torch.cat([table, box]).to(device), colors.to(device), target.to(device)


def synthetic_language(config: MVTConfig, batch: int, generator: torch.Generator, device) -> tuple[torch.Tensor, torch.Tensor]:
    """Random token embeddings (B, L, D) and a mask (B, L) of 12 real tokens: the text encoder's shapes."""
    tokens = torch.randn(batch, config.lang_len, config.lang_dim, generator=generator)
    mask = torch.arange(config.lang_len)[None].expand(batch, -1) < min(12, config.lang_len)
    return tokens.to(device), mask.to(device)


def synthetic_batch(config: MVTConfig, renderer: OrthoRenderer, batch: int, points: int, generator: torch.Generator, device,
                    augmentation: AugmentationConfig | None = None) -> dict:
    """A training batch made on `device`: clouds (augmented: a random translation and yaw, applied
    to cloud and target alike), rendered, and their targets (rotation bins and flags drawn at random)."""
    rng = np.random.default_rng(int(torch.randint(0, 2**31, (1,), generator=generator)))
    clouds, colors, targets = [], [], []
    for _ in range(batch):
        p, c, t = synthetic_scene(renderer.workspace, points, generator, device)
        if augmentation is not None:
            move = rng.uniform(-augmentation.translation_m, augmentation.translation_m, 3)
            yaw = float(rng.uniform(-augmentation.yaw_deg, augmentation.yaw_deg))
            p = transform_points(p, move, yaw, renderer.workspace.center)
            t = transform_points(t[None], move, yaw, renderer.workspace.center)[0]
        clouds.append(p)
        colors.append(c)
        targets.append(t)
    views = renderer.render_batch(clouds, colors)
    uv, _ = renderer.project(torch.stack(targets)[:, None, :])  # (B, V, 1, 2)
    lang, mask = synthetic_language(config, batch, generator, device)
    return {
        "views": views,
        "proprio": torch.rand(batch, config.proprio_dim, generator=generator).to(device),
        "lang": lang,
        "lang_mask": mask,
        "targets": {
            "heatmaps": gaussian_heatmap_targets(uv[:, :, 0], renderer.image_size),
            "rotation_bins": torch.randint(0, config.rotation_bins, (batch, 3), generator=generator).to(device),
            "gripper_open": torch.randint(0, 2, (batch,), generator=generator).to(device),
            "ignore_collisions": torch.randint(0, 2, (batch,), generator=generator).to(device),
        },
    }


def to_device(batch: dict, device) -> dict:
    return {k: to_device(v, device) if isinstance(v, dict) else v.to(device) for k, v in batch.items()}


def renderer_for(config: MVTConfig, splat_radius_px: int = 1) -> OrthoRenderer:
    return OrthoRenderer(Workspace(tuple(config.workspace_center), config.workspace_size_m), image_size=config.image_size,
                         splat_radius_px=splat_radius_px)


# ---------------------------------------------------------------------------------------------
# Checks


def relative_difference(a: torch.Tensor, b: torch.Tensor) -> float:
    """max |a - b| / max |b| (b the CPU fp32 reference)."""
    a, b = a.detach().float().cpu(), b.detach().float().cpu()
    return float((a - b).abs().max() / b.abs().max().clamp_min(1e-12))


def check_row(name: str, difference: float, tolerance: float) -> dict:
    return {"check": name, "difference": difference, "tolerance": tolerance, "passed": bool(difference <= tolerance)}


def run_checks(config: MVTConfig, device, batch: int = 2, points: int = 20000) -> list[dict]:
    """The GPU (`device`) against the CPU: renderer, forward, gradients, decoding, one training step.
    Without dropout: the two devices draw different masks."""
    config = replace(config, dropout=0.0)
    rows = []
    renderer = renderer_for(config)
    g = torch.Generator().manual_seed(0)
    p, c, _ = synthetic_scene(renderer.workspace, points, g, "cpu")
    differs = (renderer.render(p.to(device), c.to(device)).cpu() - renderer.render(p, c)).abs().amax(dim=1) > RENDER_TOL  # (V, S, S)
    rows.append(check_row("renderer: share of pixels that differ", float(differs.float().mean()), RENDER_PIXELS))

    torch.manual_seed(0)
    model_cpu = MVT(config).eval()
    model_dev = copy.deepcopy(model_cpu).to(device)
    inputs = synthetic_batch(config, renderer, batch, points, g, "cpu")
    args = (inputs["views"], inputs["proprio"], inputs["lang"], inputs["lang_mask"])
    args_dev = tuple(a.to(device) for a in args)
    reference = model_cpu(*args)
    for precision, tol in (("fp32", FORWARD_FP32_REL), ("bf16", FORWARD_BF16_REL)):
        with torch.no_grad():
            out = model_dev(*args_dev, precision=precision)
        worst = max(relative_difference(getattr(out, k), getattr(reference, k)) for k in ("heatmaps", "rotation", "gripper", "collision"))
        rows.append(check_row(f"MVT forward, {precision} against CPU fp32", worst, tol))

    for model, a in ((model_cpu, args), (model_dev, args_dev)):
        model.zero_grad()
        rvt_losses(model(*a), to_device(inputs["targets"], a[0].device))["total"].backward()
    worst = max(relative_difference(pd.grad, pc.grad) for pc, pd in zip(model_cpu.parameters(), model_dev.parameters()) if pc.grad is not None)
    rows.append(check_row("MVT backward, fp32 gradients", worst, GRADIENT_FP32_REL))

    logits = reference.heatmaps
    rows.append(check_row("decoding: heatmaps -> point (m)", float((heatmaps_to_point(logits.to(device), renderer).cpu() - heatmaps_to_point(logits, renderer)).abs().max()),
                          DECODE_TOL_M))

    before = [p.detach().clone() for p in model_cpu.parameters()]
    losses, updates = {}, {}
    for name, model, dev in (("cpu", model_cpu, "cpu"), ("device", model_dev, device)):
        optimizer = Lamb(model.parameters(), lr=1e-3)
        step = to_device(inputs, dev)
        losses[name], _ = optimizer_step(model, optimizer, step["views"], step["proprio"], step["lang"], step["lang_mask"], step["targets"])
        updates[name] = [p.detach().cpu() - b for p, b in zip(model.parameters(), before)]
    finite = all(bool(torch.isfinite(v)) for v in losses["device"].values())
    worst = max(relative_difference(losses["device"][k], losses["cpu"][k]) for k in losses["cpu"])
    rows.append(check_row("training step, fp32: losses", worst if finite else float("inf"), STEP_FP32_REL))
    moved = [(d, c) for d, c in zip(updates["device"], updates["cpu"]) if c.abs().max() > 0]
    worst = max(relative_difference(d, c) for d, c in moved) if moved else float("inf")
    rows.append(check_row("training step, fp32: LAMB updates of the weights", worst, GRADIENT_FP32_REL))
    return rows


# ---------------------------------------------------------------------------------------------
# Measurements


def timed(fn, repeats: int, sync) -> list[float]:
    """Seconds of each of `repeats` calls of fn(), after one warm-up call, synchronized."""
    fn()
    out = []
    for _ in range(repeats):
        sync()
        t0 = time.perf_counter()
        fn()
        sync()
        out.append(time.perf_counter() - t0)
    return out


def measure_decisions(name: str, config: MVTConfig, renderer: OrthoRenderer, copies: int, precision: str, device, repeats: int,
                      points: int, sync) -> dict:
    """Batch-1 decisions: render the cloud, the shifted copies, forward, combine, decode the point and bins."""
    torch.manual_seed(0)
    model = MVT(config).to(device).eval()
    g = torch.Generator().manual_seed(1)
    p, c, _ = synthetic_scene(renderer.workspace, points, g, device)
    lang, mask = synthetic_language(config, 1, g, device)
    proprio = torch.rand(1, config.proprio_dim, generator=g).to(device)
    moves = shift_pattern(copies, config.patch_size)

    @torch.no_grad()
    def decide():
        views = shifted_copies(renderer.render(p, c), moves, renderer)
        out = model(views, proprio.expand(copies, -1), lang.expand(copies, -1, -1), mask.expand(copies, -1), precision=precision)
        if copies > 1:
            out = combine(out, moves, renderer)
        return heatmaps_to_point(out.heatmaps[0], renderer), out.rotation[0].argmax(-1), out.gripper[0].argmax()

    seconds = timed(decide, repeats, sync)
    median = statistics.median(seconds)
    return {"model": name, "parameters_m": round(model.num_parameters() / 1e6, 2), "copies": copies, "precision": precision,
            "median_ms": median * 1e3, "decisions_per_s": 1.0 / median}


def measure_training(config: MVTConfig, device, batch: int, steps: int, points: int, precision: str, sync) -> dict:
    """Paper-recipe steps on synthetic batches made on the device: augmentation, rendering, targets,
    forward, losses, backward, LAMB. Returns samples/s (batch making included) and peak memory."""
    torch.manual_seed(0)
    model = MVT(config).to(device)
    optimizer = Lamb(model.parameters(), lr=1e-4)
    renderer = renderer_for(config)
    g = torch.Generator().manual_seed(2)
    if device.type == "cuda":
        torch.cuda.reset_peak_memory_stats(device)

    def step():
        b = synthetic_batch(config, renderer, batch, points, g, device, AugmentationConfig())
        optimizer_step(model, optimizer, b["views"], b["proprio"], b["lang"], b["lang_mask"], b["targets"], precision=precision, grad_clip_norm=1.0)

    seconds = timed(step, steps, sync)
    median = statistics.median(seconds)
    peak = torch.cuda.max_memory_allocated(device) / 2**30 if device.type == "cuda" else None
    return {"model": "paper", "batch": batch, "precision": precision, "median_step_ms": median * 1e3, "samples_per_s": batch / median,
            "peak_gpu_memory_gib": peak}


def shipped_model() -> tuple[str, MVTConfig, OrthoRenderer, int] | None:
    """(name, model config, renderer, test-time copies) of the shipped checkpoint, from its config.json alone."""
    folder, _ = default_checkpoint()
    if folder is None:
        return None
    config = json.loads((folder / "config.json").read_text())
    model = MVTConfig.from_dict(config["model"]["config"])
    r = config["renderer"]
    renderer = OrthoRenderer(Workspace(tuple(r["workspace"]["center"]), r["workspace"]["size"]), image_size=r["image_size"], splat_radius_px=r["splat_radius_px"])
    return folder.name, model, renderer, int((config.get("inference") or {}).get("test_time_shifts", 1))


def tiny(config: MVTConfig) -> MVTConfig:
    """A small model of the same structure, for --self-test on a CPU."""
    return replace(config, image_size=22, attention_dim=32, attention_heads=2, attention_head_dim=16, view_layers=1, joint_layers=1,
                   lang_len=8, lang_dim=16, image_channels=8, proprio_channels=8, decoder_channels=8, head_hidden=[16, 16], dropout=0.0,
                   patch_size=11)


# ---------------------------------------------------------------------------------------------


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="make gpu-check", description=__doc__.split("\n\n")[0])
    ap.add_argument("--out", default="bench_output", help="folder for gpu.json (default bench_output)")
    ap.add_argument("--self-test", action="store_true", help="the same code on the CPU, tiny (make test)")
    args = ap.parse_args(argv)
    if args.self_test:
        device, paper, repeats, train_batch, train_steps, points = torch.device("cpu"), tiny(MVTConfig.paper()), 1, 2, 1, 2000
    elif not torch.cuda.is_available():
        print("make gpu-check: no CUDA device (torch.cuda.is_available() is False; torch "
              f"{torch.__version__}, built for CUDA {torch.version.cuda}). Run it on a machine with an NVIDIA GPU "
              "and a CUDA build of PyTorch, or use SELF_TEST=1 for the CPU self-test.", file=sys.stderr)
        return 1
    else:
        device, paper, repeats, train_batch, train_steps, points = torch.device("cuda"), MVTConfig.paper(), 20, 24, 10, 20000
    torch.backends.cuda.matmul.allow_tf32 = False  # the checks compare fp32 with fp32
    torch.backends.cudnn.allow_tf32 = False
    sync = torch.cuda.synchronize if device.type == "cuda" else (lambda: None)

    check_rows = run_checks(paper, device, points=points)
    print_table(f"GPU checks: {device} against the CPU", check_rows)

    decision_rows = [measure_decisions("paper", paper, renderer_for(paper), 1, precision, device, repeats, points, sync) for precision in ("fp32", "bf16")]
    shipped = shipped_model()
    if shipped is not None:
        name, config, renderer, copies = shipped
        if args.self_test:
            config, renderer = tiny(config), renderer_for(tiny(config))
        for k in sorted({1, copies}):
            decision_rows.append(measure_decisions(name, config, renderer, k, "fp32", device, repeats, points, sync))
    print_table(f"Decisions at batch 1 (render + forward + decode), target >= {TARGET_DECISIONS_PER_S:g}/s for the paper preset", decision_rows)

    train_rows = [measure_training(paper, device, train_batch, train_steps, points, "bf16", sync)]
    print_table(f"Training, paper preset, bf16, rendering and augmentation on the device, target >= {TARGET_TRAIN_SAMPLES_PER_S:g} samples/s",
                train_rows)

    passed = all(r["passed"] for r in check_rows)
    path = write_json(Path(args.out) / "gpu.json", "gpu", check_rows + decision_rows + train_rows, self_test=args.self_test, passed=passed,
                      checks=check_rows, decisions=decision_rows, training=train_rows,
                      gpu=torch.cuda.get_device_name(0) if device.type == "cuda" else None)
    print(f"wrote {path}; checks {'passed' if passed else 'FAILED'}")
    return 0 if passed else 1


if __name__ == "__main__":
    sys.exit(main())
