"""The `rvt-ros bench` subcommands that need no ROS graph (model, render, train), and the probes
(`probes`): each prints a table and/or writes JSON (rvt_ros.report). Nothing imports a benchmark."""
