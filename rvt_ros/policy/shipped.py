"""Which checkpoint a node or tool uses when none is named: the lookup, written once.

    resolve_checkpoint("")          # -> (Path, "installed with the package"), or (None, why not)
    resolve_checkpoint("runs/x")    # -> (Path("runs/x"), "given")
    resolve_checkpoint("none")      # -> (None, "none asked for")

An empty setting looks, in order, at:
1. the environment variable RVT_ROS_CHECKPOINT (a checkpoint folder);
2. share/rvt_ros/checkpoints/rvt_suite_cpu under each install prefix: this Python's (`pip install .`)
   and each of $AMENT_PREFIX_PATH (`colcon build`);
3. checkpoints/rvt_suite_cpu beside the package (a source checkout).
A folder counts when it holds a config.json. No torch here: tools import it to say what they run.
"""
from __future__ import annotations

import os
import sys
from pathlib import Path

#: The checkpoint that ships with the package (checkpoints/<name>/ in the source tree).
SHIPPED_NAME = "rvt_suite_cpu"
#: Names the default checkpoint folder, ahead of the installed one.
CHECKPOINT_ENV = "RVT_ROS_CHECKPOINT"
#: The setting that asks for no checkpoint at all (an untrained model, or renderer parameters).
NO_CHECKPOINT = "none"
_SHARE = Path("share") / "rvt_ros" / "checkpoints" / SHIPPED_NAME


def _is_checkpoint(path: Path) -> bool:
    return (path / "config.json").is_file()


def install_prefixes() -> list[Path]:
    """This Python's prefix, then the entries of $AMENT_PREFIX_PATH (a colcon workspace's packages)."""
    prefixes = [Path(sys.prefix)] + [Path(p) for p in os.environ.get("AMENT_PREFIX_PATH", "").split(os.pathsep) if p]
    return list(dict.fromkeys(prefixes))


def default_checkpoint() -> tuple[Path | None, str]:
    """(folder, where it was found) of the checkpoint used when none is named (module docstring),
    or (None, what was looked at). A $RVT_ROS_CHECKPOINT without a config.json is an error, not
    skipped: raises ValueError."""
    named = os.environ.get(CHECKPOINT_ENV, "")
    if named:
        if not _is_checkpoint(Path(named)):
            raise ValueError(f"${CHECKPOINT_ENV}={named}: no config.json there")
        return Path(named).resolve(), f"${CHECKPOINT_ENV}"
    for prefix in install_prefixes():
        if _is_checkpoint(prefix / _SHARE):
            return (prefix / _SHARE).resolve(), "installed with the package"
    source = Path(__file__).resolve().parents[2] / "checkpoints" / SHIPPED_NAME
    if _is_checkpoint(source):
        return source, "the source tree"
    return None, (f"no checkpoint found: ${CHECKPOINT_ENV} is unset, no {_SHARE} under {[str(p) for p in install_prefixes()]}, "
                  f"and no {source}")


def resolve_checkpoint(setting: str | None) -> tuple[Path | None, str]:
    """A checkpoint setting (a node parameter, a flag) -> (folder or None, where from):
    "none" -> (None, "none asked for"); a path -> (that path, "given"); "" or None -> default_checkpoint()."""
    setting = (setting or "").strip()
    if setting == NO_CHECKPOINT:
        return None, "none asked for"
    if setting:
        return Path(setting), "given"
    return default_checkpoint()
