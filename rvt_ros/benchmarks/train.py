"""`rvt-ros bench train`: training throughput (samples/s) of `rvt-ros train`'s own step, cpu preset by default.

One timed iteration is exactly what the trainer does per step: draw the global batch (task-uniform),
SE(3)-augment every cloud and action, render the 5 views (OrthoRenderer.render_batch), build the targets,
forward + the paper's losses + backward + LAMB. Rows split the time into data (sampling, augmentation,
rendering, targets) and model (forward, backward, optimizer), then profile a few more steps part by
part (PARTS, the trainer's torch.profiler labels: ms per sample) and measure the floor, forward +
losses + backward alone on one ready batch in fp32 and in bf16. Why the floor is where it is: the
matrix products' GFLOP per sample over the machine's measured fp32 matrix-product rate
(matmul_bound_ms_per_sample). <out>/train.png stacks the parts.

Data: --data bags (real fused clouds) or, by default, synthetic clouds of --points points spread over
the lower half of the workspace cube (the shape of a fused tabletop cloud; about what 4 cameras of
128x128 leave inside the cube). Prints a table and writes <out>/train.json. On a shared machine the
numbers are noisy: read them with that caveat (the least disturbed step is reported beside the mean).
"""
from __future__ import annotations

import dataclasses
import statistics
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import torch
from matplotlib.figure import Figure
from torch.profiler import ProfilerActivity, profile
from torch.utils.flop_counter import FlopCounterMode

from rvt_ros.core.workspace import Workspace
from rvt_ros.data.dataset import Sample
from rvt_ros.learning.train import SampleSet, TrainConfig, Trainer, load_data
from rvt_ros.policy.losses import rvt_losses
from rvt_ros.policy.precision import native_bf16, resolve_precision
from rvt_ros.policy.proprio import make_proprio
from rvt_ros.policy.rotation import euler_deg_to_quat
from rvt_ros.report import BenchConfig, parse_bench, print_table, write_json


def synthetic_samples(n: int, points: int, seed: int = 0, workspace=None) -> list:
    """n Samples with random tabletop-like clouds (points (points, 3) in the lower half of the cube)."""
    ws = workspace or Workspace.sim_table()
    rng = np.random.default_rng(seed)
    out = []
    for k in range(n):
        p = ws.lower + rng.uniform(0, 1, (points, 3)) * np.array([ws.size, ws.size, ws.size / 2])
        target = ws.lower + rng.uniform(0.2, 0.8, 3) * ws.size
        out.append(Sample(p.astype(np.float32), rng.uniform(0, 1, (points, 3)).astype(np.float32), "stack the red block on the blue block",
                          make_proprio(bool(k % 2), [0.04, 0.04], k % 5, 25), target.astype(np.float32),
                          euler_deg_to_quat([180.0, 0.0, rng.uniform(-90, 90)]).astype(np.float32), bool(k % 2), False, float(k), k % 5))
    return out


#: The parts of a step, as the trainer labels them (torch.profiler.record_function), in order.
PARTS = ("samples", "augment", "render", "targets", "language", "forward", "loss", "backward", "optimizer", "log")


def profile_parts(trainer: Trainer, steps: int) -> dict[str, float]:
    """ms per sample of each of PARTS over `steps` trainer steps: the wall time of the labelled ranges
    under torch.profiler (which adds a little to every operator)."""
    with profile(activities=[ProfilerActivity.CPU]) as prof:
        for _ in range(steps):
            trainer.train_step(trainer.batch_for_step(trainer.step))
    totals = {e.key: e.cpu_time_total for e in prof.key_averages() if e.key in PARTS}  # us, all steps
    return {part: totals.get(part, 0.0) / 1e3 / (steps * trainer.config.batch_size) for part in PARTS}


def forward_backward_floor(trainer: Trainer, batch, precision: str, steps: int) -> float:
    """ms per sample of the model's forward + losses + backward alone, on one ready batch (no data,
    no optimizer): what a step cannot go below with this model, batch and precision."""
    model = trainer.model.train()
    times = []
    for _ in range(steps + 1):  # the first is a warm-up
        t0 = time.perf_counter()
        out = model(batch.views, batch.proprio, batch.lang, batch.lang_mask, precision=precision)
        rvt_losses(out, batch.targets, trainer.loss_weights)["total"].backward()
        model.zero_grad(set_to_none=True)
        times.append(time.perf_counter() - t0)
    return 1000 * statistics.median(times[1:]) / trainer.config.batch_size


def matmul_gflop_per_sample(trainer: Trainer, batch) -> float:
    """GFLOP of the matrix products (mm, addmm, bmm: torch's FlopCounterMode, which does not count the
    CPU flash attention) in one forward + losses + backward, per sample."""
    with FlopCounterMode(display=False) as counter:
        out = trainer.model(batch.views, batch.proprio, batch.lang, batch.lang_mask)
        rvt_losses(out, batch.targets, trainer.loss_weights)["total"].backward()
    trainer.model.zero_grad(set_to_none=True)
    return counter.get_total_flops() / 1e9 / trainer.config.batch_size


def matmul_gflops(config, batch_size: int, repeats: int = 10) -> float:
    """The machine's fp32 matrix-product rate (GFLOP/s) on the model's largest product: the
    feed-forward's (batch x tokens, attention_dim) @ (attention_dim, 4 attention_dim)."""
    tokens = config.lang_len + config.num_views * config.tokens_per_side**2
    a, b = torch.randn(batch_size * tokens, config.attention_dim), torch.randn(config.attention_dim, 4 * config.attention_dim)
    a @ b  # warm-up
    t0 = time.perf_counter()
    for _ in range(repeats):
        a @ b
    return 2 * a.shape[0] * a.shape[1] * b.shape[1] * repeats / (time.perf_counter() - t0) / 1e9


def run(config, samples, tasks, steps: int, device: str = "cpu", profile_steps: int = 2) -> dict:

    trainer = Trainer(config, SampleSet(samples, tasks), device=device)
    sync = torch.cuda.synchronize if trainer.device.type == "cuda" else (lambda: None)
    for _ in range(2):  # warm-up (allocator, kernels, text cache)
        trainer.train_step(trainer.batch_for_step(trainer.step))
    data_t, model_t, total_t = [], [], []
    for _ in range(steps):
        sync()
        t0 = time.perf_counter()
        batch = trainer.batch_for_step(trainer.step)
        sync()
        t1 = time.perf_counter()
        trainer.train_step(batch)
        sync()
        t2 = time.perf_counter()
        data_t.append(t1 - t0)
        model_t.append(t2 - t1)
        total_t.append(t2 - t0)
    B = config.batch_size
    points = float(np.mean([len(samples[int(i)].points) for i in range(min(len(samples), 16))]))
    parts = profile_parts(trainer, profile_steps)
    batch = trainer.batch_for_step(trainer.step)
    floors = {f"floor_{p}_ms_per_sample": forward_backward_floor(trainer, batch, p, max(2, profile_steps)) for p in ("fp32", "bf16")}
    gflop, rate = matmul_gflop_per_sample(trainer, batch), matmul_gflops(trainer.model_config, B)
    floors.update(matmul_gflop_per_sample=gflop, matmul_gflops=rate, matmul_bound_ms_per_sample=1000 * gflop / rate)
    return {
        "preset": config.preset, "precision": trainer.precision, "batch": B, "device": str(trainer.device),
        "threads": torch.get_num_threads(), "points_per_cloud": round(points), "params_M": round(trainer.model.num_parameters() / 1e6, 3),
        "samples_per_s": B * steps / sum(total_t), "best_step_samples_per_s": B / min(total_t),
        "data_ms_per_sample": 1000 * sum(data_t) / (B * steps), "model_ms_per_sample": 1000 * sum(model_t) / (B * steps),
        "step_ms_median": 1000 * statistics.median(total_t), "steps": steps,
        **{f"{k}_ms_per_sample": v for k, v in parts.items()}, **floors,
    }


def plot_parts(rows: list[dict], path: Path) -> Path:
    """A stacked bar of the parts of a step per row (ms per sample), the forward + backward floors marked."""
    fig = Figure(figsize=(11, 2.6 + 0.6 * len(rows)))
    ax = fig.subplots()
    colors = dict(zip(PARTS, [f"C{i}" for i in range(len(PARTS))]))
    for y, row in enumerate(rows):
        left = 0.0
        for part in PARTS:
            width = row[f"{part}_ms_per_sample"]
            ax.barh(y, width, left=left, color=colors[part], label=part if y == 0 else None)
            left += width
        marks = (("floor_fp32_ms_per_sample", "k-", "forward + backward floor, fp32"), ("floor_bf16_ms_per_sample", "k:", "forward + backward floor, bf16"),
                 ("matmul_bound_ms_per_sample", "r--", "matrix products at the machine's fp32 rate"))
        for key, style, label in marks:
            ax.plot([row[key], row[key]], [y - 0.45, y + 0.45], style, label=label if y == 0 else None)
    ax.set_yticks(range(len(rows)), [f"{r['preset']}, {r['precision']}, batch {r['batch']}" for r in rows])
    ax.set_xlabel("ms per sample (profiled steps)")
    ax.legend(fontsize=7, loc="center left", bbox_to_anchor=(1.01, 0.5))
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    return path


@dataclass
class TrainBenchConfig(BenchConfig):
    config: str = field(default="cpu", metadata={"help": "cpu | paper | FILE.yaml (as rvt-ros train)"})
    data: list | None = field(default=None, metadata={"help": "bags to draw samples from (default: synthetic clouds)"})
    points: int = field(default=30000, metadata={"help": "points per synthetic cloud"})
    steps: int = field(default=8, metadata={"help": "timed steps per row (after 2 warm-up steps)"})
    batch_size: int | None = field(default=None, metadata={"help": "default: the config's"})
    precisions: str | None = field(default=None, metadata={"help": "comma-separated, e.g. bf16,fp32 (default: the config's)"})
    threads: int = field(default=2, metadata={"help": "torch threads"})
    device: str = field(default="cpu", metadata={"help": "cpu | cuda"})


def main(argv: list[str] | None = None) -> int:
    args = parse_bench(TrainBenchConfig, argv, "train", __doc__.split("\n")[0])
    torch.set_num_threads(args.threads)
    config = TrainConfig.load(args.config)
    if args.batch_size:
        config = dataclasses.replace(config, batch_size=args.batch_size)
    if args.data:
        ds, tasks, _, _ = load_data(args.data, config, Path(args.out) / "cache")
        samples, source = ds, f"bags {args.data}"
    else:
        samples = synthetic_samples(32, args.points)
        tasks, source = ["synthetic"] * len(samples), f"synthetic clouds of {args.points} points"
    rows = []
    for precision in (args.precisions or config.precision).split(","):
        c = dataclasses.replace(config, precision=precision)
        rows.append(run(c, samples, tasks, args.steps, args.device))
    print_table(f"rvt-ros train step throughput ({source}; augmentation + rendering + LAMB step included)", rows)
    print(f"CPU: {torch.backends.cpu.get_cpu_capability()}, native bf16: {native_bf16('cpu')} (precision auto: "
          f"{resolve_precision('auto', args.device)})")
    path = write_json(args.result_path("train"), "train", rows, data=source, target_samples_per_s=15, parts=list(PARTS),
                      caveat="shared machine: timings are noisy; best_step is the least disturbed step")
    chart = plot_parts(rows, args.result_path("train").with_suffix(".png"))
    print(f"wrote {path} and {chart}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
