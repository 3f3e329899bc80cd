"""The Python environments rvt_ros runs in besides the one running now (no rclpy here): the
ManiSkill world needs numpy < 2 (`make install-maniskill` builds `.venv-maniskill`), so its nodes and
processes run that environment's interpreter."""
from __future__ import annotations

import os
import sys
from pathlib import Path

#: The other environments (a launch profile's `environment:` key).
ENVIRONMENTS = ("maniskill",)


def environment_python(name: str) -> str:
    """The interpreter of environment `name`: $RVT_ROS_<NAME>_PYTHON, else the source tree's
    .venv-<name>/bin/python (what `make install-<name>` builds). Raises ValueError if absent."""
    if name not in ENVIRONMENTS:
        raise ValueError(f"unknown environment {name!r}; known: {list(ENVIRONMENTS)}")
    python = os.environ.get(f"RVT_ROS_{name.upper()}_PYTHON") or str(Path(__file__).resolve().parents[2] / f".venv-{name}" / "bin" / "python")
    if not Path(python).exists():
        raise ValueError(f"environment {name!r} is not installed ({python} missing): run `make install-{name}`")
    return python


def environment_env(env: dict, python: str) -> dict:
    """`env` for a child that runs `python` of another virtual environment: this one's library
    paths and ament prefix are dropped for that one's (its ROS wheels' start-up hook, told by
    _ROS_WHEELS_BOOTSTRAP_COMPLETE that it ran, adds their LD_LIBRARY_PATH and re-executes)."""
    prefix = str(Path(python).parent.parent)
    env = dict(env)
    env.pop("_ROS_WHEELS_BOOTSTRAP_COMPLETE", None)
    libs = [p for p in env.get("LD_LIBRARY_PATH", "").split(os.pathsep) if p and not p.startswith(sys.prefix)]
    if libs:
        env["LD_LIBRARY_PATH"] = os.pathsep.join(libs)
    else:
        env.pop("LD_LIBRARY_PATH", None)
    prefixes = [p for p in env.get("AMENT_PREFIX_PATH", "").split(os.pathsep) if p and p != sys.prefix]
    env["AMENT_PREFIX_PATH"] = os.pathsep.join(prefixes + [prefix])
    return env
