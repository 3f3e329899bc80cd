"""Moved to rvt_ros.core.workspace (the cube is shared by control, data and policy); this path re-exports it."""
from rvt_ros.core.workspace import *  # noqa: F401,F403
from rvt_ros.core.workspace import VIEW_NAMES, VIEWS, View, Workspace  # noqa: F401
