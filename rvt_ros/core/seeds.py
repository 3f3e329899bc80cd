"""Which scene seeds are for what: one registry, used by `rvt-ros generate`, `train` and `eval`.

A scene is a pure function of (task, variation, seed), so a seed range is a set of scenes:
- train (0-99999): demonstrations; generate's default.
- validation (100000-199999): every tuning decision (checkpoints, hyperparameters, test-time
  settings) is made here, and training's held-out error comes from here. The scenes at
  100000-100049 have been looked at many times: they say nothing about unseen scenes.
- test (400000-499999): reported results only. No tuning decision looks at it; training refuses it.
Seeds outside the three ranges belong to none (a range of your own; eval says so).
"""
from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class SeedRange:
    """Seeds start..stop-1 and what they are for."""

    name: str
    start: int
    stop: int
    purpose: str

    def __contains__(self, seed: int) -> bool:
        return self.start <= int(seed) < self.stop

    def __str__(self) -> str:
        return f"{self.name} ({self.start}-{self.stop - 1})"


TRAIN = SeedRange("train", 0, 100_000, "demonstrations")
VALIDATION = SeedRange("validation", 100_000, 200_000, "tuning: every decision about a model or its settings")
TEST = SeedRange("test", 400_000, 500_000, "reported results only; never tuned on, never trained on")
RANGES = (TRAIN, VALIDATION, TEST)


def range_of(seed: int) -> SeedRange | None:
    """The range `seed` is in, or None."""
    return next((r for r in RANGES if seed in r), None)


def ranges_of(seeds) -> dict[str, int]:
    """{range name (or "none"): how many of `seeds` lie in it}, in registry order."""
    counts: dict[str, int] = {}
    for s in seeds:
        r = range_of(s)
        counts[r.name if r else "none"] = counts.get(r.name if r else "none", 0) + 1
    order = [r.name for r in RANGES] + ["none"]
    return {k: counts[k] for k in order if k in counts}


def describe(seeds) -> str:
    """A line for people: "validation range (100000-199999): 25 seeds" or the mix of ranges."""
    counts = ranges_of(seeds)
    parts = [f"{next((str(r) for r in RANGES if r.name == k), 'no registered range')}: {n} seed{'s' * (n != 1)}" for k, n in counts.items()]
    return "; ".join(parts) or "no seeds"
