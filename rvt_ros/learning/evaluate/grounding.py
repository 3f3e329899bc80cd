"""`rvt-ros eval grounding`: how often a checkpoint's command check (rvt_ros.policy.grounding) refuses
what it should, and never what it should not.

    rvt-ros eval grounding [--checkpoint DIR] [--split validation|test] [--tune] [--out DIR]

Groundable: every variation's canonical command, its training templates and its held-out wordings
of the split (rvt_ros.learning.evaluate.held_out), each in a scene of its own task. Ungroundable:
the split of ungroundable.yaml, each in the scene it names (else the suite's scenes in turn).
Scenes are built at seeds of the split's range (validation 100000-, test 400000-) and give the
check their objects as the simulator's /sim/episode does. Prints refusals per task and overall, and
how many groundable commands of trained variations are acted on as their canonical command (the
nearest trained command, Verdict.trained_command; a variation the checkpoint was not trained on is
acted on as typed);
writes grounding.json and grounding.png (the similarity of each command to its nearest trained
wording, groundable against ungroundable, with the threshold).

--tune (validation only) sets the checkpoint's threshold: MARGIN below the lowest similarity of a
groundable validation command, written into its config.json "language" record. A checkpoint
trained before the record existed gets one from its training episodes' scenes (--add-record).
"""
from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np
import pybullet as pb
import yaml
from matplotlib.figure import Figure
from tqdm import tqdm

from rvt_ros.core import seeds as seed_registry
from rvt_ros.learning.evaluate.held_out import held_out_wordings
from rvt_ros.learning.train.samples import episode_meta, language_record, scene_facts
from rvt_ros.policy.checkpoint import read_config
from rvt_ros.policy.grounding import Grounding, SceneObjects
from rvt_ros.policy.shipped import resolve_checkpoint
from rvt_ros.policy.text import make_text_encoder
from rvt_ros.policy.wordings import WordingConfig, WordingFamilies
from rvt_ros.report import write_result
from rvt_ros.sim import tasks as registry

UNGROUNDABLE = Path(__file__).with_name("ungroundable.yaml")
MARGIN = 0.03  # below the lowest groundable validation similarity: room for wordings not written down


def ungroundable_commands(split: str) -> list[dict]:
    """[{"command", "scene" (task or None)}] of ungroundable.yaml's split, repeats expanded."""
    entries = yaml.safe_load(UNGROUNDABLE.read_text())[split]
    return [{"command": e["command"] * int(e.get("repeat", 1)), "scene": e.get("scene")} for e in entries]


class Scenes:
    """Built scenes' objects, one per (task, variation), at seeds of a range (a DIRECT pybullet client)."""

    def __init__(self, seed_start: int):
        self.seed_start, self.client, self._cache = seed_start, pb.connect(pb.DIRECT), {}

    def episode(self, task: str, variation: int, seed: int | None = None) -> dict:
        """The /sim/episode fields the check reads ("bodies", "descriptions") of the scene at `seed`
        (default: the range's start + variation)."""
        seed = self.seed_start + variation if seed is None else seed
        key = (task, variation, seed)
        if key not in self._cache:
            pb.resetSimulation(physicsClientId=self.client)
            scene = registry.build_task(self.client, task, variation, seed)
            self._cache[key] = {"task": task, "variation": variation, "seed": scene.seed, "description": scene.description,
                                "descriptions": list(scene.descriptions), "bodies": [b.to_dict() for b in scene.bodies]}
        return self._cache[key]

    def close(self):
        pb.disconnect(self.client)


def record_from_episodes(episodes: list[dict], wordings: dict) -> dict:
    """A "language" record for a checkpoint trained before records existed: its training episodes'
    scenes rebuilt (task, variation, seed) for their descriptions and objects."""
    scenes = Scenes(0)
    metas = [episode_meta(scenes.episode(e["task"], int(e["variation"]), int(e["seed"])))
             for e in {(e["task"], int(e["variation"])): e for e in episodes}.values()]
    scenes.close()
    families = WordingFamilies(config=WordingConfig(**wordings))
    for m in metas:
        families.add_scene(m["descriptions"])
    return language_record({m["description"]: m["task"] for m in metas}, families, scene_facts(metas, families))


def cases(split: str, scenes: Scenes) -> list[dict]:
    """Every command of the measurement: {"command", "task", "kind" (canonical|template|held-out|ungroundable), "episode",
    "canonical" (the variation's canonical command; None for an ungroundable one)}."""
    out = []
    for task in registry.task_names():
        t = registry.get_task(task)
        for v in range(t.num_variations()):
            ep = scenes.episode(task, v)
            d = ep["descriptions"]
            out += [{"command": w, "task": task, "kind": kind, "episode": ep, "canonical": d[0]}
                    for kind, ws in (("canonical", d[:1]), ("template", d[1:]), ("held-out", held_out_wordings(task, d[0], split)))
                    for w in ws]
    names = registry.task_names()
    for k, e in enumerate(ungroundable_commands(split)):
        task = e["scene"] or names[k % len(names)]
        out.append({"command": e["command"], "task": task, "kind": "ungroundable", "episode": scenes.episode(task, 0), "canonical": None})
    return out


def compare(grounding: Grounding, todo: list[dict]) -> list:
    """Grounding.compare for every case, in batches (the encoding is the slow part)."""
    out = []
    for i in tqdm(range(0, len(todo), 64), desc="commands", unit="batch", leave=False):
        out += grounding.compare([c["command"] for c in todo[i : i + 64]])
    return out


def summarize(results: list[dict]) -> dict:
    """{kind: {"refused", "of", "trained", "as_canonical"}} and per task for the groundable kinds;
    trained: commands of a trained variation; as_canonical: of them, those acted on as its canonical command."""
    summary = {}
    for r in results:
        for key in (r["kind"], f"{r['kind']}/{r['task']}"):
            s = summary.setdefault(key, {"refused": 0, "of": 0, "trained": 0, "as_canonical": 0})
            s["refused"] += int(not r["ok"])
            s["of"] += 1
            s["trained"] += int(r["trained"])
            s["as_canonical"] += int(r["trained"] and r["ok"] and r["acted_on"] == r["canonical"])
    return summary


def plot(results: list[dict], threshold: float, path) -> Path:
    fig = Figure(figsize=(8, 3.5))
    ax = fig.subplots()
    bins = np.linspace(0, 1, 51)
    for kind, color in (("canonical", "tab:green"), ("template", "tab:olive"), ("held-out", "tab:blue"), ("ungroundable", "tab:red")):
        sims = [r["similarity"] for r in results if r["kind"] == kind and r["similarity"] is not None]
        if sims:
            ax.hist(sims, bins=bins, alpha=0.6, color=color, label=f"{kind} ({len(sims)})")
    ax.axvline(threshold, color="k", ls="--", label=f"threshold {threshold:.2f}")
    ax.set_xlabel("cosine similarity to the nearest trained wording")
    ax.set_ylabel("commands")
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    return Path(path)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="rvt-ros eval grounding", description=__doc__.splitlines()[0])
    ap.add_argument("--checkpoint", default="", help="checkpoint folder (default: the shipped one)")
    ap.add_argument("--split", default="validation", choices=("validation", "test"))
    ap.add_argument("--tune", action="store_true", help="set the checkpoint's threshold from this (validation) split")
    ap.add_argument("--add-record", action="store_true", help="give a checkpoint without a language record one from its training episodes")
    ap.add_argument("--out", default="eval_grounding", help="output folder")
    args = ap.parse_args(argv)
    if args.tune and args.split != "validation":
        print("rvt-ros eval grounding: --tune only on the validation split (the test split is never tuned on)", file=sys.stderr)
        return 2
    path, how = resolve_checkpoint(args.checkpoint)
    if path is None:
        print(f"rvt-ros eval grounding: no checkpoint ({how})", file=sys.stderr)
        return 2
    config_path = Path(path) / "config.json"
    config = read_config(path)
    record = config.get("language")
    if record is None:
        if not args.add_record:
            print(f"rvt-ros eval grounding: {path} has no language record; --add-record makes one from its training episodes", file=sys.stderr)
            return 2
        record = record_from_episodes(config["training"]["data"]["episodes"], {"mode": "templates"})
    encoder = make_text_encoder(config["text_encoder"])
    seed_start = (seed_registry.VALIDATION if args.split == "validation" else seed_registry.TEST).start
    scenes = Scenes(seed_start)
    todo = cases(args.split, scenes)
    scenes.close()
    grounding = Grounding(record, encoder, min_similarity=0.0 if args.tune else None)
    compared = compare(grounding, todo)
    scene_objects = [SceneObjects.from_episode(c["episode"]) for c in todo]
    verdicts = grounding.judge_many(compared, scene_objects)
    if args.tune:
        groundable = [v.similarity for c, v in zip(todo, verdicts) if c["kind"] != "ungroundable" and v.similarity is not None]
        record["min_similarity"] = round(float(min(groundable)) - MARGIN, 3)
        grounding.min_similarity = record["min_similarity"]
        verdicts = grounding.judge_many(compared, scene_objects)
        config["language"] = record
        config_path.write_text(json.dumps(config, indent=2))  # as rvt_ros.policy.checkpoint writes it
        print(f"threshold {record['min_similarity']:.3f} written into {config_path}")
    trained = set(grounding.trained)
    results = [{"command": c["command"][:120], "task": c["task"], "kind": c["kind"], "ok": v.ok, "reason": v.reason,
                "nearest": v.command, "similarity": v.similarity, "acted_on": v.trained_command or c["command"][:120],
                "canonical": c["canonical"], "trained": c["canonical"] in trained} for c, v in zip(todo, verdicts)]
    summary = summarize(results)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    print(f"{'commands':<32} refused      of a trained variation: acted on as its canonical command")
    for key in sorted(summary):
        s = summary[key]
        print(f"{key:<32} {s['refused']:>4} of {s['of']:<5}"
              + ("" if key.startswith("ungroundable") else f"  {s['as_canonical']:>4} of {s['trained']}"))
    missed = [r for r in results if r["kind"] == "ungroundable" and r["ok"]]
    false = [r for r in results if r["kind"] != "ungroundable" and not r["ok"]]
    for r in missed[:20]:
        print(f"  not refused: {r['command']!r} in a {r['task']} scene (nearest {r['nearest']!r}, {r['similarity']:.2f})")
    for r in false[:20]:
        print(f"  refused: {r['command']!r} ({r['reason']})")
    for r in [r for r in results if r["ok"] and r["trained"] and r["acted_on"] != r["canonical"]][:20]:
        print(f"  acted on {r['acted_on']!r}, not {r['canonical']!r}: {r['command']!r}")
    write_result(out / "grounding.json", {"checkpoint": str(path), "split": args.split, "threshold": grounding.min_similarity,
                                          "summary": summary, "results": results})
    print(f"wrote {plot(results, grounding.min_similarity, out / 'grounding.png')}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
