"""Held-out wordings of the suite's commands, for evaluation only (`rvt-ros eval --wordings held-out`).

One YAML file per task in held_out_wordings/, written by hand and independently of the training
generator (rvt_ros.policy.wordings): other verbs and sentence shapes. Each entry is a regular
expression over a canonical command and the wordings its named groups fill, split into
`validation` (for tuning) and `test` (frozen, never tuned on). No training path imports this
module (test/test_wordings.py checks it).
"""
from __future__ import annotations

import re
from functools import lru_cache
from pathlib import Path

import yaml

FOLDER = Path(__file__).with_name("held_out_wordings")
SPLITS = ("validation", "test")


@lru_cache(maxsize=None)
def _entries(task: str) -> tuple:
    path = FOLDER / f"{task}.yaml"
    if not path.is_file():
        raise KeyError(f"no held-out wordings for task {task!r} (expected {path})")
    return tuple((re.compile(e["pattern"]), {s: tuple(e[s]) for s in SPLITS}) for e in yaml.safe_load(path.read_text()))


def held_out_wordings(task: str, canonical: str, split: str = "test") -> list[str]:
    """The `split` wordings of `task`'s canonical command `canonical`; KeyError if none matches."""
    if split not in SPLITS:
        raise ValueError(f"split must be one of {SPLITS}, got {split!r}")
    for pattern, splits in _entries(task):
        m = pattern.fullmatch(canonical.strip().lower())
        if m:
            return [w.format(**m.groupdict()) for w in splits[split]]
    raise KeyError(f"no held-out wording of {task} matches {canonical!r}")


def tasks_with_held_out() -> list[str]:
    return sorted(p.stem for p in FOLDER.glob("*.yaml"))
