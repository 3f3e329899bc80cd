"""Does the policy read its command? Each sample predicted with its own command and with another variation's.

    python -m rvt_ros.benchmarks.probes.language_probe --checkpoint checkpoints/rvt_suite_cpu --data /tmp/rvt_data/bags \
        --cache-dir /tmp/rvt_data/cache [--bags-per-task 8] [--out probe.json]

For every keyframe sample of `bags-per-task` demonstrations per task (spread over the bags in name
order), the agent predicts twice from the same observation: with the sample's own command and
with the first description of the next variation of the same task (which names another drawer,
tap, colour or order). A policy that grounds the command moves its target when the command names
another part (the drawer handles are 13 cm apart, the taps 16 cm); one that reads only the scene
does not. The first decision of an episode (step 0) is where that matters most: later, the arm
itself already stands where the demonstration was going. A third prediction takes the same command
in one of its held-out validation wordings (rvt_ros.learning.evaluate.held_out): a policy that
follows the meaning, not the template's words, keeps its target there.

Prints per task, for step 0 and for the later steps: the median translation error with the own
command (mm) and the share of samples within HIT_MM of the demonstration's target, the median
shift of the target under the other command (mm), the share of samples whose gripper flag flips,
how far apart the text encoder puts the two commands (the lowest cosine similarity between
their tokens at the same position: 1 = the same words), and with the held-out wording the share
within HIT_MM and the median shift from the own command's target; then the same pooled over all
tasks ("all" in the JSON, beside "tasks"). Writes the numbers as JSON.
Given rvt_ros/benchmarks/probes/paired_scenes.py bags, every scene is probed under each of its commands.
"""
from __future__ import annotations

import argparse
from collections import defaultdict

import numpy as np
import torch

from rvt_ros.benchmarks.probes import probe_data
from rvt_ros.learning.evaluate.held_out import held_out_wordings
from rvt_ros.report import write_result
from rvt_ros.sim import tasks as registry

HIT_MM = 50.0  # a first target this close is at the right part: drawer handles are 130 mm apart, taps 160 mm


def other_command(task: str, variation: int) -> str:
    """The first description of the next variation of `task` (cyclically)."""
    t = registry.get_task(task)
    return t.descriptions((variation + 1) % t.num_variations())[0]


def token_cosine(encoder, a: str, b: str) -> float:
    """Lowest cosine similarity between the token embeddings of commands a and b, position by
    position over the positions both fill (1.0: the encoder cannot tell them apart there)."""
    ea, eb = encoder.encode(a), encoder.encode(b)
    both = ea.mask & eb.mask
    return float(torch.nn.functional.cosine_similarity(ea.tokens[both], eb.tokens[both], dim=1).min())


def hits_by_variation(errors_mm, variations) -> dict:
    """{"variation": [samples within HIT_MM, samples]}, in variation order (string keys, as in JSON)."""
    out = {}
    for v, e in sorted(zip(variations, errors_mm)):
        hits = out.setdefault(str(v), [0, 0])
        hits[0] += int(e < HIT_MM)
        hits[1] += 1
    return out


def main(argv=None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    probe_data.add_arguments(ap, bags_per_task=8)
    args = ap.parse_args(argv)

    agent, ds, bags_of = probe_data.load(args)
    chosen = {b for bags in bags_of.values() for b in bags}

    rows = defaultdict(lambda: {"error_mm": [], "shift_mm": [], "gripper_flip": [], "token_cosine": [], "variation": [],
                                "wording_error_mm": [], "wording_shift_mm": []})  # (task, phase) -> lists
    for i in range(len(ds)):
        b = ds.bag_of(i)
        if b not in chosen:
            continue
        ep, s = ds.episodes[b], ds[i]
        own = agent.act(s.points, s.colors, s.command, s.proprio)
        command = other_command(ep["task"], int(ep["variation"]))
        other = agent.act(s.points, s.colors, command, s.proprio)
        row = rows[(ep["task"], "step 0" if s.step == 0 else "later")]
        row["error_mm"].append(1000 * float(np.linalg.norm(own.position - s.position)))
        row["shift_mm"].append(1000 * float(np.linalg.norm(own.position - other.position)))
        row["gripper_flip"].append(bool(own.gripper_open != other.gripper_open))
        row["token_cosine"].append(token_cosine(agent.text_encoder, s.command, command))
        row["variation"].append(int(ep["variation"]))
        # the same command in a held-out validation wording (other verbs and sentence shapes)
        held = held_out_wordings(ep["task"], s.command, "validation")
        reworded = agent.act(s.points, s.colors, held[i % len(held)], s.proprio)
        row["wording_error_mm"].append(1000 * float(np.linalg.norm(reworded.position - s.position)))
        row["wording_shift_mm"].append(1000 * float(np.linalg.norm(own.position - reworded.position)))

    result = {"checkpoint": args.checkpoint, "bags_per_task": args.bags_per_task, "tasks": {}}
    print(f"| task | decision | samples | median error, own command | within {HIT_MM:.0f} mm | the same per variation | median target shift, other command | "
          "gripper flag flips | lowest token cosine, own vs other command | within 50 mm, held-out wording | median target shift, held-out wording |")
    print("|---|---|---|---|---|---|---|---|---|---|---|")
    for (task, phase), r in sorted(rows.items()):
        summary = {"samples": len(r["error_mm"]), "error_median_mm": float(np.median(r["error_mm"])),
                   "hit_share": float(np.mean(np.asarray(r["error_mm"]) < HIT_MM)),
                   "hits_by_variation": hits_by_variation(r["error_mm"], r["variation"]),
                   "shift_median_mm": float(np.median(r["shift_mm"])), "gripper_flip": float(np.mean(r["gripper_flip"])),
                   "token_cosine_median": float(np.median(r["token_cosine"])),
                   "wording_hit_share": float(np.mean(np.asarray(r["wording_error_mm"]) < HIT_MM)),
                   "wording_shift_median_mm": float(np.median(r["wording_shift_mm"]))}
        result["tasks"].setdefault(task, {})[phase] = summary
        print(f"| {task} | {phase} | {summary['samples']} | {summary['error_median_mm']:.0f} mm | "
              f"{100 * summary['hit_share']:.0f} % | "
              f"{', '.join(f'v{v} {h}/{n}' for v, (h, n) in summary['hits_by_variation'].items())} | {summary['shift_median_mm']:.0f} mm | {100 * summary['gripper_flip']:.0f} % | {summary['token_cosine_median']:.2f} | "
              f"{100 * summary['wording_hit_share']:.0f} % | {summary['wording_shift_median_mm']:.0f} mm |")
    print(f"\n| all tasks | samples | within {HIT_MM:.0f} mm, own command | within {HIT_MM:.0f} mm, held-out wording | "
          "median target shift, held-out wording | median target shift, other command |")
    print("|---|---|---|---|---|---|")
    for phase in ("step 0", "later"):
        r = {k: [x for (_, p), row in rows.items() if p == phase for x in row[k]] for k in ("error_mm", "wording_error_mm", "wording_shift_mm", "shift_mm")}
        if not r["error_mm"]:
            continue
        summary = {"samples": len(r["error_mm"]), "hit_share": float(np.mean(np.asarray(r["error_mm"]) < HIT_MM)),
                   "wording_hit_share": float(np.mean(np.asarray(r["wording_error_mm"]) < HIT_MM)),
                   "wording_shift_median_mm": float(np.median(r["wording_shift_mm"])), "shift_median_mm": float(np.median(r["shift_mm"]))}
        result.setdefault("all", {})[phase] = summary
        print(f"| {phase} | {summary['samples']} | {100 * summary['hit_share']:.0f} % | {100 * summary['wording_hit_share']:.0f} % | "
              f"{summary['wording_shift_median_mm']:.1f} mm | {summary['shift_median_mm']:.0f} mm |")
    write_result(args.out, result)
    return result


if __name__ == "__main__":
    main()
