"""Command-line flags derived from a config dataclass, so that a default and its help are written
once, on the field:

    @dataclass
    class EvalConfig:
        episodes: int = field(default=25, metadata={"help": "episodes per task and repeat"})

    add_arguments(parser, EvalConfig, flags={"seed_start": "--seeds"})
    config = from_arguments(EvalConfig, parser.parse_args(argv))

A field becomes --its-name (underscores as dashes) unless `flags` or metadata["flag"] names it;
`bool` becomes a switch (with a --no- form when it is on by default); `list` / `tuple` take
several values (metadata["type"]: their element type, default str), or, with metadata["append"],
one value per repeated flag; `X | None` takes an X and defaults to None. metadata may also give
metavar and choices, "hidden" (a flag for tests, left out of --help) and "positional" (a list
given as the trailing words). A field without a default is a required flag (unless `overrides`).
Fields in `skip` get no flag (the caller sets them).
"""
from __future__ import annotations

import argparse
from dataclasses import MISSING, fields

_TYPES = {"int": int, "float": float, "str": str}


def _default(f):
    if f.default is not MISSING:
        return f.default
    if f.default_factory is not MISSING:
        return f.default_factory()
    return None


def add_arguments(parser: argparse.ArgumentParser, cls, flags: dict[str, str] | None = None, skip=(), only=None,
                  overrides: bool = False) -> None:
    """One flag per field of dataclass `cls` (see the module docstring); only: just these fields.
    overrides: a flag not given is left out of the parsed namespace (its value comes from elsewhere,
    e.g. a preset the flags override), and the help shows the class default as the fallback."""
    for f in fields(cls):
        if f.name in skip or (only is not None and f.name not in only):
            continue
        meta = f.metadata
        flag = (flags or {}).get(f.name) or meta.get("flag") or "--" + f.name.replace("_", "-")
        default = _default(f)
        kind = str(f.type).replace(" ", "").split("|")
        base = next((k for k in kind if k != "None"), "str")
        text = meta.get("help", "")
        if default not in (None, False, "", [], ()) and "default" not in text:
            shown = " ".join(map(str, default)) if isinstance(default, (list, tuple)) else default
            shown = f"the preset's, {shown} in {cls.__name__}" if overrides else shown
            text = f"{text} (default {shown})" if text else f"default {shown}"
        if overrides:
            default = argparse.SUPPRESS
        options = {"dest": f.name, "help": argparse.SUPPRESS if meta.get("hidden") else text.replace("%", "%%")}
        if f.default is MISSING and f.default_factory is MISSING and not overrides:
            options["required"] = True
        if "metavar" in meta:
            options["metavar"] = meta["metavar"]
        if "choices" in meta:
            options["choices"] = meta["choices"]
        if meta.get("positional"):
            parser.add_argument(f.name, nargs="*", default=default, help=options["help"], metavar=meta.get("metavar"))
        elif base == "bool":  # a switch; one that is on by default also gets its --no- form
            action = argparse.BooleanOptionalAction if default is True else "store_true"
            parser.add_argument(flag, action=action, default=bool(default), **options)
        elif meta.get("append"):
            parser.add_argument(flag, action="append", type=meta.get("type", str), default=default, **options)
        elif base.split("[")[0] in ("list", "tuple"):
            parser.add_argument(flag, nargs="+", type=meta.get("type", str), default=default, **options)
        else:
            parser.add_argument(flag, type=meta.get("type", _TYPES.get(base, str)), default=default, **options)


def from_arguments(cls, args: argparse.Namespace, **values):
    """An instance of `cls` from parsed arguments: every field that has a flag, plus `values`."""
    given = {f.name: getattr(args, f.name) for f in fields(cls) if hasattr(args, f.name)}
    return cls(**{**given, **values})
