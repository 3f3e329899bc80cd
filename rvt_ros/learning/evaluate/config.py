"""EvalConfig: what an evaluation is a function of (checkpoint, tasks, seeds, episodes, commands),
and the scenes it runs."""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from rvt_ros.core import seeds as seed_registry
from rvt_ros.core.limits import MAX_STEPS
from rvt_ros.learning.evaluate.held_out import held_out_wordings
from rvt_ros.policy.precision import PRECISION_CHOICES
from rvt_ros.policy.wordings import WordingFamilies
from rvt_ros.sim import maniskill
from rvt_ros.sim.tasks import task_names, variation_for_seed

DEFAULT_SEED_START = seed_registry.VALIDATION.start  # tuning happens on validation scenes
WORDINGS = ("canonical", "training", "held-out", "held-out-validation")
WORLDS = ("pybullet", "maniskill")


@dataclass
class EvalConfig:
    """See rvt_ros.learning.evaluate. Each field's default and help are the `rvt-ros eval` flag's
    (rvt_ros.core.arguments); untrained_seed and ros_timeout_s have no flag."""

    checkpoint: str | None = field(default=None, metadata={"help": "checkpoint folder (rvt_ros.policy.checkpoint)"})
    world: str = field(default="pybullet", metadata={"choices": WORLDS, "help": (
        "the simulator: our pybullet suite, or ManiSkill3's Panda tasks (make install-maniskill), where success is ManiSkill's "
        "verdict and the baselines are its motion planner and a replay of another seed's planner waypoints")})
    tasks: list = field(default_factory=lambda: ["all"], metadata={"help": "task names or 'all' (every registered task)"})
    episodes: int = field(default=25, metadata={"help": "episodes per task and repeat"})
    seed_start: int = field(default=DEFAULT_SEED_START, metadata={
        "metavar": "S", "help": f"first seed (default {DEFAULT_SEED_START}, the {seed_registry.VALIDATION} range; report "
                                f"results from the {seed_registry.TEST} range); must not overlap the training seeds"})
    repeats: int = field(default=1, metadata={"help": "repeats, each a fresh block of --episodes seeds"})
    groups: int = field(default=5, metadata={"help": "seed groups for the std when --repeats is 1"})
    max_steps: int = field(default=MAX_STEPS, metadata={"help": f"keyframes per episode at most (<= {MAX_STEPS})"})
    variations: list | None = field(default=None, metadata={"type": int, "help": "variations (default: all; variation = list[seed % len])"})
    command: str | None = field(default=None, metadata={"help": "evaluate with this free-text command (one task)"})
    wordings: str = field(default="canonical", metadata={"choices": WORDINGS, "help": (
        "the words each episode sends: canonical (the training template), training (a wording as training draws it), "
        "held-out (the frozen test wordings), held-out-validation (the wordings for tuning)")})
    refuse_ungrounded: bool = field(default=True, metadata={"help": "check each command first, as policy_node does "
                                    "(rvt_ros.policy.grounding): a refused command is a failed episode, no keyframe decided"})
    nearest_trained_command: bool = field(default=True, metadata={"help": "act, as policy_node does, on the nearest trained command "
                                          "with the command's slot words (colours, counts, sides) in their order, where one exists "
                                          "(rvt_ros.policy.grounding); else on the words sent"})
    allow_untrained: bool = field(default=False, metadata={"help": "without --checkpoint: a random cpu-preset model (fixed seed)"})
    untrained_seed: int = 0
    baselines: str = field(default="run", metadata={"help": "'run' (expert + replay on the same scenes), 'none', or a baselines.json"})
    camera_size: int = field(default=128, metadata={"help": "simulated camera width = height, px"})
    precision: str | None = field(default=None, metadata={"choices": PRECISION_CHOICES, "help": (
        "inference precision (default: the checkpoint's, fp32 without one; auto: bf16 where the CPU runs it natively)")})
    test_time_shifts: int | None = field(default=None, metadata={
        "metavar": "K", "help": "decide from K copies of the scene moved over the patch grid (policy.shift_ensemble; "
                                "default: the checkpoint's; 1 = the views alone)"})
    out: str = field(default="eval", metadata={"help": "output folder"})
    ros: bool = field(default=False, metadata={"help": "run the episodes through the ROS node graph"})
    compare: bool = field(default=False, metadata={"help": "with --ros: also in process, and report the agreement"})
    ros_timeout_s: float = 900.0
    workers: int = field(default=1, metadata={"help": "processes for the in-process episodes and baselines, each with its own "
                                                      "simulator and 1 torch thread"})

    def __post_init__(self):
        if list(self.tasks) == ["all"]:
            self.tasks = list(task_names()) if self.world == "pybullet" else maniskill.task_names()

    def variation_for(self, task: str, seed: int) -> int:
        """The variation a seed's scene is evaluated with (rvt_ros.learning.evaluate's rule; ManiSkill's tasks have one)."""
        return variation_for_seed(task, seed, self.variations) if self.world == "pybullet" else 0

    def command_for(self, task: str, descriptions, index: int) -> str:
        """The words episode `index` sends: --command, else by --wordings: the scene's canonical
        description (descriptions[0]), a training draw from its family (rvt_ros.policy.wordings,
        a function of the index), or the held-out wordings of the task in turn."""
        descriptions = list(descriptions)
        if self.command:
            return self.command
        if self.wordings == "training":
            families = WordingFamilies()
            families.add_scene(descriptions)
            return families.draw(descriptions[0], np.random.default_rng([index, 3]))
        if self.wordings in ("held-out", "held-out-validation"):
            held = held_out_wordings(task, descriptions[0], "test" if self.wordings == "held-out" else "validation")
            return held[index % len(held)]
        return descriptions[0]

    def scenes(self) -> list[tuple[str, int, int, int]]:
        """[(task, variation, seed, repeat)] in evaluation order."""
        out = []
        for t in self.tasks:
            for r in range(self.repeats):
                for k in range(self.episodes):
                    seed = self.seed_start + r * self.episodes + k
                    out.append((t, self.variation_for(t, seed), seed, r))
        return out


class SeedOverlapError(ValueError):
    """Evaluation seeds that the checkpoint was trained on."""
