"""Benchmark reporting: every `rvt-ros bench NAME` prints a table and writes the same rows as JSON
to --out/NAME.json; its flags come from a BenchConfig subclass (parse_bench)."""
from __future__ import annotations

import argparse
import json
import os
import platform
import time
from dataclasses import dataclass, field
from pathlib import Path

from rvt_ros.core.arguments import add_arguments, from_arguments


@dataclass
class BenchConfig:
    """What every benchmark's config has: the folder its NAME.json goes to."""

    out: str = field(default="bench_output", metadata={"help": "folder for the result JSON"})

    def result_path(self, name: str) -> Path:
        return Path(self.out) / f"{name}.json"


def parse_bench(cls, argv, name: str, description: str):
    """`rvt-ros bench NAME` flags from the fields of `cls` (a BenchConfig) -> an instance."""
    parser = argparse.ArgumentParser(prog=f"rvt-ros bench {name}", description=description)
    add_arguments(parser, cls)
    return from_arguments(cls, parser.parse_args(argv))


def machine() -> dict:
    import torch  # lazy: torch only to describe the machine; light tools import report

    from rvt_ros.policy.precision import native_bf16  # lazy: loads torch, as above

    return {
        "cpu": platform.processor() or platform.machine(),
        "cpu_capability": torch.backends.cpu.get_cpu_capability(),  # AVX2, AVX512, ...: what torch's kernels use
        "native_bf16": native_bf16("cpu"),
        "cores": os.cpu_count(),
        "torch": torch.__version__,
        "torch_threads": torch.get_num_threads(),
        "cuda": torch.cuda.get_device_name(0) if torch.cuda.is_available() else None,
        "date": time.strftime("%Y-%m-%d %H:%M:%S"),
    }


def print_table(title: str, rows: list[dict]) -> str:
    """Render rows (dicts with the same keys) as a markdown table, print and return it."""
    if not rows:
        text = f"## {title}\n(no rows)\n"
    else:
        keys = list(rows[0].keys())
        fmt = lambda v: f"{v:.3g}" if isinstance(v, float) else str(v)  # noqa: E731
        lines = ["| " + " | ".join(keys) + " |", "|" + "---|" * len(keys)]
        lines += ["| " + " | ".join(fmt(r.get(k, "")) for k in keys) + " |" for r in rows]
        text = f"## {title}\n" + "\n".join(lines) + "\n"
    print(text)
    return text


def write_json(path: str | Path, name: str, rows: list[dict], **extra) -> Path:
    """Write {"benchmark": name, "machine": ..., "rows": rows, ...} to path; returns the path."""
    return _write(path, {"benchmark": name, "machine": machine(), "rows": rows, **extra}, indent=2)


def write_result(path: str | Path | None, result: dict) -> Path | None:
    """A diagnostic's --out: write `result` as JSON to path (nothing when path is None) and say so."""
    if path is None:
        return None
    path = _write(path, result, indent=1)
    print(f"wrote {path}")
    return path


def _write(path: str | Path, data: dict, indent: int) -> Path:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(data, indent=indent))
    return path
