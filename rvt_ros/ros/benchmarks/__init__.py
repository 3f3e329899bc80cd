"""The `rvt-ros bench` subcommands that launch and drive a node graph (sim, record, control,
decision); each prints a table and writes JSON (rvt_ros.report)."""
