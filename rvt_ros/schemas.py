"""JSON Schemas of the structured `std_msgs/String` topics (files in msg_schemas/).

`parse(name, text)` is how every node reads such a message: it returns the dict, or raises
`SchemaError` with a reason a person can act on. Nothing that fails here is ever acted on.
"""
from __future__ import annotations

import json
from functools import lru_cache
from pathlib import Path

import jsonschema


class SchemaError(ValueError):
    """A structured message that is not JSON, or does not validate against its schema."""


def schema_dir() -> Path:
    """msg_schemas/ of the source tree, or share/rvt_ros/msg_schemas of an installed prefix."""
    here = Path(__file__).resolve().parent
    for candidate in (here.parent / "msg_schemas", here / "msg_schemas"):
        if candidate.is_dir():
            return candidate
    import sys

    installed = Path(sys.prefix) / "share" / "rvt_ros" / "msg_schemas"
    if installed.is_dir():
        return installed
    raise FileNotFoundError("msg_schemas/ not found next to the rvt_ros package or in share/rvt_ros")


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
