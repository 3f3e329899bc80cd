"""Moved to rvt_ros.core.franka (robot facts are shared by every layer); this path re-exports it."""
from rvt_ros.core.franka import *  # noqa: F401,F403
