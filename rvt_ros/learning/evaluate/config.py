"""EvalConfig: what an evaluation is a function of (checkpoint, tasks, seeds, episodes, commands),
and the scenes it runs."""
from __future__ import annotations

from dataclasses import dataclass

from rvt_ros.core import seeds as seed_registry
from rvt_ros.core.limits import MAX_STEPS
from rvt_ros.sim.tasks import variation_for_seed

DEFAULT_SEED_START = seed_registry.VALIDATION.start  # tuning happens on validation scenes


@dataclass
class EvalConfig:
    """See rvt_ros.learning.evaluate. checkpoint: folder (None with allow_untrained: a random cpu-preset
    model, fixed seed); baselines: "run" (expert + replay on the same scenes), "none", or a JSON of
    a previous run's baselines; camera_size: px of the simulated cameras."""

    checkpoint: str | None
    tasks: list
    episodes: int = 25
    seed_start: int = DEFAULT_SEED_START
    repeats: int = 1
    groups: int = 5
    max_steps: int = MAX_STEPS
    variations: list | None = None
    command: str | None = None
    paraphrases: bool = False
    allow_untrained: bool = False
    untrained_seed: int = 0
    baselines: str = "run"
    camera_size: int = 128
    precision: str = "fp32"
    test_time_shifts: int | None = None  # copies of the scene per decision (policy.shift_ensemble); None: the checkpoint's
    out: str = "eval"
    ros: bool = False
    compare: bool = False
    ros_timeout_s: float = 900.0
    workers: int = 1  # in-process episodes over this many processes, each with its own simulator

    def variation_for(self, task: str, seed: int) -> int:
        """The variation a seed's scene is evaluated with (the module docstring's rule)."""
        return variation_for_seed(task, seed, self.variations)

    def command_for(self, descriptions, index: int) -> str:
        """The words episode `index` sends: --command, else with --paraphrases the scene's other
        descriptions in turn, else its canonical one (descriptions[0])."""
        descriptions = list(descriptions)
        if self.command:
            return self.command
        if self.paraphrases and len(descriptions) > 1:
            return descriptions[1 + index % (len(descriptions) - 1)]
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
