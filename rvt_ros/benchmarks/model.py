"""`rvt-ros bench model`: MVT presets on this machine.

Rows:
- forward: parameters, batch-1 forward latency (median) and peak memory, for the cpu and paper presets in
  fp32 and bf16 autocast; for the paper preset also the "official-style" computation of the same model
  and weights (explicit einsum/softmax attention, conv(bilinear upsample(x)) at full resolution), measured
  in the same run, and the ratio.
- train: cpu-preset training throughput (samples/s), with and without rendering the point clouds.
- checkpoint: the model stage of a trained checkpoint's decision (default the shipped one), with its
  shifted copies and with one.
- agent: Agent.act latency of the cpu preset (rendering, cached text, forward, decoding; the part of
  policy_node's decision latency that is the policy's -- capture and fusion are not in it).
- decode: heatmaps_to_point latency at 110 and 220 px.
Each measurement runs in a fresh process (clean peak-memory numbers). Prints tables and writes
<out>/model.json. The machine may be shared: numbers are noisy, read them with that caveat.
"""
from __future__ import annotations

import multiprocessing
import statistics
import time
import types
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import torch
import torch.nn.functional as F

from rvt_ros.core.memory import keep_freed_memory
from rvt_ros.core.workspace import Workspace
from rvt_ros.perception.render import OrthoRenderer
from rvt_ros.policy.agent import Agent
from rvt_ros.policy.checkpoint import read_config, test_time_shifts
from rvt_ros.policy.decode import heatmaps_to_point
from rvt_ros.policy.losses import gaussian_heatmap_targets, rvt_losses
from rvt_ros.policy.mvt import MVT, Attention, LightDecoder, MVTConfig, UpsampleConv
from rvt_ros.policy.proprio import make_proprio
from rvt_ros.policy.shipped import resolve_checkpoint
from rvt_ros.report import BenchConfig, parse_bench, print_table, write_json


def _memory_mb(field: str) -> float:
    for line in Path("/proc/self/status").read_text().splitlines():
        if line.startswith(field + ":"):
            return int(line.split()[1]) / 1024
    return float("nan")


def _reference_attention(self, x, key_mask=None):
    """Attention as the official code computes it: einsum, explicit softmax, dropout on the matrix."""
    B, N, _ = x.shape
    q, k, v = self.qkv(self.norm(x)).view(B, N, 3, self.heads, self.head_dim).permute(2, 0, 3, 1, 4)
    sim = torch.einsum("bhid,bhjd->bhij", q, k) * self.head_dim**-0.5
    if key_mask is not None:
        sim = sim.masked_fill(~key_mask[:, None, None, :], float("-inf"))
    attention = F.dropout(sim.softmax(dim=-1), self.dropout, self.training)
    y = torch.einsum("bhij,bhjd->bhid", attention, v)
    return self.out(y.transpose(1, 2).reshape(B, N, self.heads * self.head_dim))


def use_reference_computation(model) -> None:
    """Switch a model (in place) to the official-style computation; same weights, same numbers."""

    for module in model.modules():
        if isinstance(module, Attention):
            module.forward = types.MethodType(_reference_attention, module)
        if isinstance(module, (UpsampleConv, LightDecoder)):
            module.forward = module.reference
        if isinstance(module, MVT):
            module.encode_patches = module.encode_patches_reference


def _forward_job(preset: str, precision: str, reference: bool, repeats: int, threads: int) -> dict:

    torch.set_num_threads(threads)
    torch.manual_seed(0)
    c = MVTConfig.preset(preset)
    model = MVT(c).eval()
    if reference:
        use_reference_computation(model)
    views = torch.rand(1, c.num_views, c.in_channels, c.image_size, c.image_size)
    proprio, lang = torch.rand(1, c.proprio_dim), torch.randn(1, c.lang_len, c.lang_dim)
    rss_before = _memory_mb("VmRSS")
    times = []
    with torch.no_grad():
        for i in range(repeats + 1):  # the first is warm-up
            t = time.perf_counter()
            model(views, proprio, lang, precision=precision)
            if i:
                times.append(time.perf_counter() - t)
    peak = _memory_mb("VmHWM")
    return {
        "preset": preset, "precision": precision, "code": "official-style" if reference else "ours",
        "params_M": model.num_parameters() / 1e6, "forward_ms": 1000 * statistics.median(times), "forward_min_ms": 1000 * min(times),
        "peak_rss_MB": peak, "forward_extra_MB": peak - rss_before, "repeats": repeats,
    }


def _train_job(batch: int, points_per_cloud: int, steps: int, threads: int, precision: str) -> dict:

    torch.set_num_threads(threads)
    torch.manual_seed(0)
    c = MVTConfig.cpu()
    ws = Workspace(center=c.workspace_center, size=c.workspace_size_m)
    renderer = OrthoRenderer(ws, image_size=c.image_size, splat_radius_px=1)
    model = MVT(c).train()
    optimizer = torch.optim.AdamW(model.parameters(), lr=1e-4)
    lower = torch.as_tensor(ws.lower, dtype=torch.float32)

    def sample_batch():
        clouds = [lower + torch.rand(points_per_cloud, 3) * ws.size for _ in range(batch)]
        colors = [torch.rand(points_per_cloud, 3) for _ in range(batch)]
        return renderer.render_batch(clouds, colors)

    targets = lower + torch.rand(batch, 3) * ws.size
    uv, _ = renderer.project(targets[:, None, :])  # (B, V, 1, 2)
    target = {
        "heatmaps": gaussian_heatmap_targets(uv[:, :, 0], c.image_size),
        "rotation_bins": torch.randint(0, 72, (batch, 3)),
        "gripper_open": torch.randint(0, 2, (batch,)),
        "ignore_collisions": torch.randint(0, 2, (batch,)),
    }
    proprio, lang = torch.rand(batch, c.proprio_dim), torch.randn(batch, c.lang_len, c.lang_dim)
    mask = torch.zeros(batch, c.lang_len, dtype=torch.bool)
    mask[:, :8] = True
    fixed_views = sample_batch()

    def step(views):
        losses = rvt_losses(model(views, proprio, lang, mask, precision=precision), target)
        optimizer.zero_grad(set_to_none=True)
        losses["total"].backward()
        optimizer.step()

    step(fixed_views)  # warm-up
    model_times, render_times, iteration_times = [], [], []
    for _ in range(steps):
        t = time.perf_counter()
        step(fixed_views)
        model_times.append(time.perf_counter() - t)
    for _ in range(steps):  # the real loop: render a fresh batch of clouds, then step
        t = time.perf_counter()
        views = sample_batch()
        render_times.append(time.perf_counter() - t)
        step(views)
        iteration_times.append(time.perf_counter() - t)
    model_only = batch * steps / sum(model_times)
    with_render = batch * steps / sum(iteration_times)
    best_with_render = batch / min(iteration_times)  # least disturbed step on a shared machine
    render_time = sum(render_times)
    return {
        "preset": "cpu", "precision": precision, "batch": batch, "points_per_cloud": points_per_cloud,
        "samples_per_s_model": model_only, "samples_per_s_with_render": with_render,
        "best_step_samples_per_s_with_render": best_with_render,
        "render_ms_per_sample": 1000 * render_time / (steps * batch), "peak_rss_MB": _memory_mb("VmHWM"),
    }


def _random_cloud(workspace, points: int) -> tuple[np.ndarray, np.ndarray]:
    """(points, 3) float32 positions uniform in the workspace cube and (points, 3) colours in [0, 1], seed 0."""
    rng = np.random.default_rng(0)
    cloud = (workspace.lower + rng.uniform(0, workspace.size, (points, 3))).astype(np.float32)
    return cloud, rng.uniform(0, 1, (points, 3)).astype(np.float32)


def _agent_job(threads: int, repeats: int, points: int, precision: str) -> dict:
    """Agent.act with the cpu preset: render + (cached) text + forward + decode, batch 1."""

    torch.set_num_threads(threads)
    agent = Agent.untrained("cpu", precision=precision)
    cloud, colors = _random_cloud(agent.renderer.workspace, points)
    proprio = make_proprio(True, [0.04, 0.04], 0, agent.max_steps)
    agent.act(cloud, colors, "open the top drawer", proprio)  # warm-up, fills the text cache
    times = []
    for _ in range(repeats):
        t = time.perf_counter()
        agent.act(cloud, colors, "open the top drawer", proprio)
        times.append(time.perf_counter() - t)
    return {"preset": "cpu", "precision": precision, "points": points, "act_ms": 1000 * statistics.median(times), "act_min_ms": 1000 * min(times), "repeats": repeats}


def _checkpoint_job(path: str, copies: int, threads: int, repeats: int) -> dict:
    """The model stage of a decision (Agent.act_views' "model_s", the forward pass over the shifted
    copies) of a trained checkpoint, in its own precision, on the views of a random cloud, a real command's tokens."""

    torch.set_num_threads(threads)
    agent = Agent.load(path, None, copies)
    cloud, colors = _random_cloud(agent.renderer.workspace, 40000)
    views = agent.renderer.render(torch.from_numpy(cloud), torch.from_numpy(colors))
    proprio = make_proprio(True, [0.04, 0.04], 0, agent.max_steps)
    times = []
    for i in range(repeats + 2):  # two warm-up passes
        agent.act_views(views, "turn the right tap", proprio)
        if i >= 2:
            times.append(agent.last_timings["model_s"])
    return {"checkpoint": Path(path).name, "copies": len(agent.shift_moves), "precision": agent.precision, "model_ms": 1000 * statistics.median(times),
            "model_min_ms": 1000 * min(times), "repeats": repeats}


def _decode_job(threads: int, repeats: int) -> list[dict]:

    torch.set_num_threads(threads)
    rows = []
    ws = Workspace.sim_table()
    for size in (110, 220):
        r = OrthoRenderer(ws, image_size=size)
        uv, _ = r.project(torch.tensor([[0.5, 0.05, 0.1]]))
        coords = torch.arange(size, dtype=torch.float32)
        d2 = (coords[None, :, None] - uv[:, 0, 1, None, None]) ** 2 + (coords[None, None, :] - uv[:, 0, 0, None, None]) ** 2
        cases = {"peaked (trained)": -d2 / 4.5, "random": torch.randn(5, size, size), "flat (all ties)": torch.zeros(5, size, size)}
        for name, logits in cases.items():
            heatmaps_to_point(logits, r)
            times = []
            for _ in range(repeats):
                t = time.perf_counter()
                heatmaps_to_point(logits, r)
                times.append(time.perf_counter() - t)
            # extra memory: softmax (V S^2) + 3 pair tables + bound (S^2 each) + one block (2048 S)
            extra_mb = (5 * size * size + 4 * size * size + 2048 * size) * 4 / 2**20
            rows.append({"image_size": size, "heatmaps": name, "decode_ms": 1000 * statistics.median(times), "decode_min_ms": 1000 * min(times), "extra_memory_MB": extra_mb})
    return rows


def _in_fresh_process(fn, *args):
    """Run fn(*args) in a new (spawned) Python process, with malloc set as every command sets it, and return its result."""
    with ProcessPoolExecutor(max_workers=1, mp_context=multiprocessing.get_context("spawn"), initializer=keep_freed_memory) as executor:
        return executor.submit(fn, *args).result()


@dataclass
class ModelBenchConfig(BenchConfig):
    threads: int = field(default=2, metadata={"help": "torch threads"})
    repeats: int = field(default=3, metadata={"help": "timed forward passes per row (after one warm-up)"})
    presets: str = field(default="cpu,paper", metadata={"help": "comma-separated MVTConfig presets"})
    no_reference: bool = field(default=False, metadata={"help": "skip the official-style paper forward"})
    train_steps: int = field(default=4, metadata={"help": "timed training steps per row"})
    batch: int = field(default=8, metadata={"help": "training batch size"})
    points: int = field(default=40000, metadata={"help": "points per training cloud"})
    quick: bool = field(default=False, metadata={"help": "1 repeat, no reference, 2 train steps"})
    checkpoint: str = field(default="", metadata={"help": "trained checkpoint for the model-stage rows (default: the shipped one; none: skip)"})


def main(argv: list[str] | None = None) -> int:
    args = parse_bench(ModelBenchConfig, argv, "model", __doc__.split("\n")[0])
    if args.quick:
        args.repeats, args.no_reference, args.train_steps = 1, True, 2

    forward_rows, train_rows, decode_rows = [], [], []
    for preset in [p for p in args.presets.split(",") if p]:
        for precision in ("fp32", "bf16"):
            variants = [False] + ([True] if preset == "paper" and not args.no_reference else [])
            for reference in variants:
                forward_rows.append(_in_fresh_process(_forward_job, preset, precision, reference, args.repeats, args.threads))
    # ratios of our code to the official-style code, per precision (the official baseline is fp32)
    official_fp32 = next((r["forward_ms"] for r in forward_rows if r["code"] == "official-style" and r["precision"] == "fp32"), None)
    for r in forward_rows:
        if official_fp32 and r["preset"] == "paper":
            r["vs_official_fp32"] = r["forward_ms"] / official_fp32
    print_table("MVT batch-1 forward (median and min ms; peak RSS of a fresh process)", forward_rows)

    if "cpu" in args.presets.split(","):
        for precision in ("bf16", "fp32"):
            train_rows.append(_in_fresh_process(_train_job, args.batch, args.points, args.train_steps, args.threads, precision))
        print_table("cpu preset training throughput (AdamW step, incl. losses)", train_rows)
    agent_rows = []
    if "cpu" in args.presets.split(","):
        for precision in ("fp32", "bf16"):
            agent_rows.append(_in_fresh_process(_agent_job, args.threads, max(3, args.repeats * 2), args.points, precision))
        print_table("Agent.act, cpu preset (render + cached text + forward + decode; no capture/fusion)", agent_rows)
    checkpoint_rows = []
    path, _ = resolve_checkpoint(args.checkpoint)
    if path is not None:
        for copies in sorted({test_time_shifts(read_config(path)), 1}, reverse=True):
            checkpoint_rows.append(_in_fresh_process(_checkpoint_job, str(path), copies, args.threads, max(5, args.repeats * 3)))
        print_table("a trained checkpoint's model stage (the forward pass over its shifted copies, as policy_node times it)", checkpoint_rows)
    decode_rows = _in_fresh_process(_decode_job, args.threads, max(5, args.repeats * 3))
    print_table("heatmaps_to_point (exact argmax + sub-voxel refinement)", decode_rows)

    path = write_json(
        args.result_path("model"), "model", forward_rows,
        train=train_rows, agent=agent_rows, checkpoint=checkpoint_rows, decode=decode_rows, caveat="shared machine: timings are noisy",
    )
    print(f"wrote {path}")
    return 0
