"""Numeric precision of the MVT's passes: fp32, or bf16 autocast where the hardware runs bf16 natively.

bf16 autocast halves the time of a training step on a CPU with AVX-512 BF16 or AMX, and on GPUs
with bf16 units. On other CPUs (AVX2-only laptops and servers) torch emulates it, and the same
step was 6-14x slower than fp32 (docs/benchmarks.md). "auto" picks per device.

AVX2_KERNELS_ENV restricts a process's kernels to AVX2 on an x86 CPU that has more (torch's own,
oneDNN's and MKL's, by their documented variables, read when torch loads): an AVX2-only machine's
kernel path, fp32 under "auto", on a faster machine (`rvt-ros bench decision --cpu-isa avx2`).
"""
from __future__ import annotations

import torch

PRECISIONS = ("fp32", "bf16")
PRECISION_CHOICES = ("auto", *PRECISIONS)  # what configs and parameters accept
AVX2_KERNELS_ENV = {"ATEN_CPU_CAPABILITY": "avx2", "ONEDNN_MAX_CPU_ISA": "AVX2", "MKL_ENABLE_INSTRUCTIONS": "AVX2"}


def native_bf16(device: str | torch.device) -> bool:
    """True where bf16 matrix products run natively on `device`: a CUDA GPU that supports bf16, or a
    CPU with AVX-512 BF16 or AMX tiles whose AVX-512 kernels torch uses (not under AVX2_KERNELS_ENV)."""
    device = torch.device(device)
    if device.type == "cuda":
        return bool(torch.cuda.is_available() and torch.cuda.is_bf16_supported())
    if device.type == "cpu":
        checks = ("_is_avx512_bf16_supported", "_is_amx_tile_supported")  # torch >= 2.1; absent: assume not
        return torch.backends.cpu.get_cpu_capability() == "AVX512" and any(bool(getattr(torch.cpu, name, lambda: False)()) for name in checks)
    return False


def resolve_precision(precision: str, device: str | torch.device) -> str:
    """"auto" -> "bf16" where native_bf16(device), else "fp32"; "fp32" and "bf16" are kept."""
    if precision == "auto":
        return "bf16" if native_bf16(device) else "fp32"
    if precision not in PRECISIONS:
        raise ValueError(f"precision must be auto, fp32 or bf16, got {precision!r}")
    return precision
