"""`rvt-ros eval`: closed-loop success per task, in one process (or through the ROS node graph).

    rvt-ros eval --checkpoint runs/cpu/checkpoint --tasks all --episodes 25 --seeds 100000 --workers 2 --out eval/
    rvt-ros eval --checkpoint C --tasks open_drawer --variations 0 --command "pull the top drawer open" --out eval_para/
    rvt-ros eval --checkpoint C --tasks stack_blocks --episodes 2 --ros --compare --out eval_ros/
    rvt-ros eval --curve runs/cpu --tasks all --episodes 5 --seeds 100000 --out curve/
    rvt-ros eval --allow-untrained --tasks stack_blocks --episodes 1 --max-steps 3 --out /tmp/e   # interface test

Episodes: per task, repeat r in 0..R-1 evaluates seeds S + r*E .. S + (r+1)*E - 1 (E = --episodes),
variation = variations[seed % len(variations)] (default all of the task's), the same scene
function as `rvt-ros generate`. The sim is deterministic, so a repeat is a fresh block of seeds.
Each episode is EpisodeRunner over SimEnv with AgentDecider (Agent.from_checkpoint): the
checkpoint's cameras, workspace, renderer, text encoder and proprio; at most min(25, --max-steps,
the checkpoint's max_steps) keyframes. The command is the scene's canonical description, or
--command TEXT (one task), or --wordings training|held-out|held-out-validation (other words than the canonical).

Seeds must be disjoint from the training seeds: they are read from the checkpoint's training
metadata (training.data.episodes / training.seeds if present, else the bags under
training.data.data: their /sim/episode record in metadata.yaml, or their folder name), and an
overlap of (task, seed) is refused.

Outputs in --out: eval.json (every episode, per-task rows, agreement), eval.md (the table), eval.png
(bar chart: policy, the scripted expert and the replay baseline of rvt_ros.learning.experts on the
same scenes, each with its std). Success std: over repeats when R > 1, else over --groups seed groups.
baselines.json caches the expert/replay episodes (they do not depend on the checkpoint).

--ros: the same episodes through the node graph (rvt_ros.ros.launcher.Launcher: sim_node, camera_node,
fusion_node and policy_node with the checkpoint, executor_node): per episode sim_node's task,
variation and seed are set and /sim/reset called, the command sent on /rvt/command, the outcome read
from /rvt/status and /sim/episode. --compare also runs them in process and reports how far the two
first actions are apart (same seed, same checkpoint) and how often the outcomes agree.

--workers N: the in-process episodes and the baselines over N spawned processes, each with its own
simulator, the checkpoint loaded once and 1 torch thread; the records come back in scene order.

--curve RUN_DIR: evaluate every intermediate checkpoint of a training run
(RUN_DIR/checkpoints/step_*) -> curve.json + curve.png (success against training samples seen).

The package, by concern: `config` (EvalConfig, the scenes), `seeds` (the checkpoint's training
seeds), `episodes` (one in-process episode), `record` (EpisodeRecord, in process and ROS alike), `baselines` (expert and replay),
`pool` (--workers), `report` (tables, the chart), `run` (one evaluation), `curve` (--curve), `cli`.
"""
from rvt_ros.learning.evaluate.cli import build_parser, main
from rvt_ros.learning.evaluate.config import DEFAULT_SEED_START, EvalConfig, SeedOverlapError
from rvt_ros.learning.evaluate.curve import curve, finished_evaluation
from rvt_ros.learning.evaluate.episodes import camera_names, env_config, first_action, load_agent, run_policy_episode
from rvt_ros.learning.evaluate.record import EpisodeRecord
from rvt_ros.learning.evaluate.report import failure_rows, markdown, task_rows
from rvt_ros.learning.evaluate.run import evaluate
from rvt_ros.learning.evaluate.seeds import training_seeds

__all__ = [
    "DEFAULT_SEED_START", "EpisodeRecord", "EvalConfig", "SeedOverlapError", "build_parser", "camera_names", "curve", "evaluate", "failure_rows",
    "finished_evaluation", "first_action", "load_agent", "main", "env_config", "markdown", "run_policy_episode", "task_rows",
    "training_seeds",
]
