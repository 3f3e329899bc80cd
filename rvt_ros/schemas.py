"""Moved to rvt_ros.core.schemas; this path re-exports it."""
from rvt_ros.core.schemas import SchemaError, dumps, parse, schema_dir, validate  # noqa: F401
