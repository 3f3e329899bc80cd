"""JSON Schemas of the structured `std_msgs/String` topics (files in msg_schemas/).

`parse(name, text)` is how every node reads such a message: it returns the dict, or raises
`SchemaError` with a reason a person can act on. Nothing that fails here is ever acted on.
"""
from __future__ import annotations

import json
import sys
from functools import lru_cache
from pathlib import Path

import jsonschema


class SchemaError(ValueError):
    """A structured message that is not JSON, or does not validate against its schema."""


def schema_dir() -> Path:
    """msg_schemas/ of the source tree, else share/rvt_ros/msg_schemas of the prefix this package is
    installed in (pip into a venv, or colcon into install/rvt_ros), else of the ament index."""
    here = Path(__file__).resolve().parents[1]  # the rvt_ros package (this file is rvt_ros/core/schemas.py)
    candidates = [here.parent / "msg_schemas"]
    # <prefix>/lib/pythonX.Y/site-packages/rvt_ros -> <prefix>/share/rvt_ros/msg_schemas
    if len(here.parents) > 3:
        candidates.append(here.parents[2].parent / "share" / "rvt_ros" / "msg_schemas")
    candidates.append(Path(sys.prefix) / "share" / "rvt_ros" / "msg_schemas")
    for candidate in candidates:
        if candidate.is_dir():
            return candidate
    try:
        from ament_index_python.packages import get_package_share_directory  # lazy: present only in a ROS install

        installed = Path(get_package_share_directory("rvt_ros")) / "msg_schemas"
        if installed.is_dir():
            return installed
    except (ImportError, LookupError, ValueError):
        pass
    raise FileNotFoundError(f"msg_schemas/ not found in any of {[str(c) for c in candidates]} nor the ament index")


@lru_cache(maxsize=None)
def _validator(name: str) -> jsonschema.protocols.Validator:
    schema = json.loads((schema_dir() / f"{name}.schema.json").read_text())
    cls = jsonschema.validators.validator_for(schema)
    cls.check_schema(schema)
    return cls(schema)


def validate(name: str, message: dict) -> dict:
    """Validate a dict against msg_schemas/<name>.schema.json; returns it, or raises SchemaError."""
    errors = sorted(_validator(name).iter_errors(message), key=lambda e: list(e.path))
    if errors:
        e = errors[0]
        where = "/".join(str(p) for p in e.path) or "(root)"
        raise SchemaError(f"{name}: {where}: {e.message}")
    return message


def parse(name: str, text: str) -> dict:
    """Parse JSON text and validate it against schema `name`; raises SchemaError with the reason."""
    try:
        message = json.loads(text)
    except (json.JSONDecodeError, TypeError) as e:
        raise SchemaError(f"{name}: not valid JSON: {e}") from None
    if not isinstance(message, dict):
        raise SchemaError(f"{name}: expected a JSON object, got {type(message).__name__}")
    return validate(name, message)


def dumps(name: str, message: dict) -> str:
    """Validate, then serialize: we never publish what we would refuse to read."""
    return json.dumps(validate(name, message), allow_nan=False)
