"""Which trained command does a command in training's own words act on? No closed loop, text only.

    python -m rvt_ros.benchmarks.probes.trained_command_probe [--checkpoint DIR] [--draws 20] [--show] [--out probe.json]

For every variation whose canonical command the checkpoint was trained on (its config.json
"language" record), `--draws` wordings drawn from its family as training draws them
(rvt_ros.policy.wordings, the scene's descriptions at train seed = variation), each judged by the
command check with no scene (rvt_ros.policy.grounding): acted on as its own canonical command, as
another variation's of the same task, as another task's, or as typed. Prints the counts per task
and overall (`--show` lists every miss); writes them as JSON. Training's words, so nothing here is
held out: the held-out wordings are counted by `rvt-ros eval grounding`.
"""
from __future__ import annotations

import argparse
from collections import Counter, defaultdict

import numpy as np

from rvt_ros.learning.evaluate.grounding import Scenes
from rvt_ros.policy.checkpoint import read_config
from rvt_ros.policy.grounding import Grounding
from rvt_ros.policy.shipped import resolve_checkpoint
from rvt_ros.policy.text import make_text_encoder
from rvt_ros.policy.wordings import WordingFamilies
from rvt_ros.report import write_result
from rvt_ros.sim import tasks as registry

OUTCOMES = ("canonical", "other variation", "other task", "as typed")


def draws(trained: set, per_command: int) -> list[tuple[str, str, str]]:
    """(task, canonical, wording) for `per_command` training draws of every trained variation."""
    scenes, rows = Scenes(0), []
    for task in registry.task_names():
        for v in range(registry.get_task(task).num_variations()):
            descriptions = scenes.episode(task, v)["descriptions"]
            if descriptions[0] not in trained:
                continue
            families = WordingFamilies()
            families.add_scene(descriptions)
            rows += [(task, descriptions[0], families.draw(descriptions[0], np.random.default_rng([v, k, 7, len(task)])))
                     for k in range(per_command)]
    scenes.close()
    return rows


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--checkpoint", default="", help="checkpoint folder (default: the shipped one)")
    ap.add_argument("--draws", type=int, default=20, help="training draws per trained variation")
    ap.add_argument("--show", action="store_true", help="print every wording not acted on as its canonical command")
    ap.add_argument("--out", default="trained_command_probe.json")
    args = ap.parse_args(argv)
    path, how = resolve_checkpoint(args.checkpoint)
    if path is None:
        raise SystemExit(f"no checkpoint ({how})")
    config = read_config(path)
    grounding = Grounding(config["language"], make_text_encoder(config["text_encoder"]))
    rows = draws(set(grounding.trained), args.draws)
    verdicts = grounding.check_many([w for _, _, w in rows], [None] * len(rows))
    counts: dict[str, Counter] = defaultdict(Counter)
    misses = []
    for (task, canonical, wording), v in zip(rows, verdicts):
        acted = v.trained_command
        outcome = ("canonical" if acted == canonical else "as typed" if acted is None
                   else "other task" if grounding.task_of_trained[grounding.trained.index(acted)] != task else "other variation")
        counts[task][outcome] += 1
        counts["all"][outcome] += 1
        if outcome != "canonical":
            misses.append({"task": task, "wording": wording, "canonical": canonical, "acted_on": acted or wording})
    print(f"{'task':<24}" + "".join(f"{o:>17}" for o in OUTCOMES))
    for task in [t for t in counts if t != "all"] + ["all"]:
        print(f"{task:<24}" + "".join(f"{counts[task][o]:>17}" for o in OUTCOMES))
    for m in misses if args.show else []:
        print(f"  {m['task']}: {m['wording']!r} -> {m['acted_on']!r} (not {m['canonical']!r})")
    write_result(args.out, {"checkpoint": str(path), "draws": args.draws, "counts": {t: dict(c) for t, c in counts.items()}, "misses": misses})
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
