"""Probes: one-question measurements of a checkpoint, a dataset or an evaluation (each writes JSON
and prints what it found), run as `python -m rvt_ros.benchmarks.probes.<name> ...`. The experiment
log cites them; nothing imports a probe."""
