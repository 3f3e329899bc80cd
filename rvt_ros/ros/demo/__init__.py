"""`make demo` / `rvt-ros demo`: the whole ROS stack on one language command, with pictures
(`run` describes it). The package: `client` (the demo's rclpy node), `figures` (pictures and the
GIF), `run` (the run and the command line).
"""
from rvt_ros.ros.demo.run import DemoConfig, main

__all__ = ["DemoConfig", "main"]
