"""Flags derived from a config dataclass (rvt_ros.core.arguments): defaults and help written once."""
from __future__ import annotations

import argparse
from dataclasses import dataclass, field

import pytest

from rvt_ros.core.arguments import add_arguments, from_arguments
from rvt_ros.learning.evaluate import EvalConfig, build_parser


@dataclass
class Example:
    name: str = field(default="x", metadata={"help": "a name"})
    count: int = field(default=3, metadata={"help": "how many"})
    scale: float | None = None
    items: list = field(default_factory=lambda: ["a"], metadata={"help": "some items"})
    numbers: list | None = field(default=None, metadata={"type": int})
    fast: bool = field(default=False, metadata={"help": "go fast"})
    safe: bool = field(default=True, metadata={"help": "stay safe"})
    first: int = field(default=0, metadata={"flag": "--start"})
    hidden: int = 7


def parse(argv):
    p = argparse.ArgumentParser()
    add_arguments(p, Example, skip=("hidden",))
    return p, from_arguments(Example, p.parse_args(argv), hidden=8)


def test_defaults_come_from_the_fields_and_flags_parse_to_their_types():
    _, e = parse([])
    assert e == Example(hidden=8)
    _, e = parse(["--name", "y", "--count", "5", "--scale", "0.5", "--items", "b", "c", "--numbers", "1", "2", "--fast", "--start", "9"])
    assert e == Example("y", 5, 0.5, ["b", "c"], [1, 2], True, True, 9, 8)
    assert parse(["--no-safe"])[1].safe is False and parse(["--safe"])[1].safe is True  # on by default: a --no- form


def test_help_shows_each_default_once_and_skipped_fields_have_no_flag(capsys):
    p, _ = parse([])
    text = p.format_help()
    assert "how many (default 3)" in text and "some items (default a)" in text and "--start" in text
    assert "--hidden" not in text
    with pytest.raises(SystemExit):
        p.parse_args(["--count", "three"])
    assert "invalid int value" in capsys.readouterr().err


def test_eval_flags_are_the_config_fields():
    a = build_parser().parse_args(["--checkpoint", "c", "--tasks", "turn_tap", "--seeds", "400000", "--variations", "1", "--ros"])
    config = from_arguments(EvalConfig, a)
    assert (config.checkpoint, config.tasks, config.seed_start, config.variations, config.ros) == ("c", ["turn_tap"], 400000, [1], True)
    assert from_arguments(EvalConfig, build_parser().parse_args([])) == EvalConfig()  # one set of defaults
    assert len(EvalConfig().tasks) > 5  # "all": every registered task


@dataclass
class Repeated:
    set: list = field(default_factory=list, metadata={"append": True, "metavar": "K:=V", "help": "one override"})
    wait_s: float = field(default=5.0, metadata={"hidden": True})


def test_append_fields_collect_repeated_flags_and_hidden_ones_stay_out_of_help():
    p = argparse.ArgumentParser()
    add_arguments(p, Repeated)
    assert from_arguments(Repeated, p.parse_args([])) == Repeated()
    assert from_arguments(Repeated, p.parse_args(["--set", "a:=1", "--set", "b:=2", "--wait-s", "1"])) == Repeated(["a:=1", "b:=2"], 1.0)
    assert from_arguments(Repeated, p.parse_args([])) == Repeated()  # the default list was not changed
    text = p.format_help()
    assert "--set K:=V" in text and "--wait-s" not in text
