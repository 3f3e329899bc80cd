"""One evaluation run: the scenes, the policy's episodes (in process, over workers, or through the
node graph), the baselines, and eval.json / eval.md / eval.png."""
from __future__ import annotations

import json
import sys
import time
from dataclasses import asdict
from pathlib import Path

import numpy as np
import torch
from tqdm import tqdm

from rvt_ros.core import seeds as seed_registry
from rvt_ros.learning.evaluate.baselines import run_baselines
from rvt_ros.learning.evaluate.config import EvalConfig, SeedOverlapError
from rvt_ros.learning.evaluate.episodes import checkpoint_info, load_agent, make_world_env, resolve_inference, run_policy_episode, step_cap
from rvt_ros.learning.evaluate.pool import EpisodePool
from rvt_ros.learning.evaluate.report import agreement, bar_chart, failure_rows, markdown, task_rows
from rvt_ros.learning.evaluate.seeds import seed_overlap, training_seeds
from rvt_ros.sim import maniskill
from rvt_ros.sim import tasks as registry


def evaluate(config: EvalConfig, log=print, progress: bool = True, ros_episodes=None) -> dict:
    """Run the evaluation of `config`; writes eval.json / eval.md / eval.png into config.out; returns the summary.
    ros_episodes: the ROS layer's runner of scenes through the node graph, needed for config.ros
    (rvt_ros.ros.eval_client.run_ros_episodes; the ROS layer passes it, this layer never imports it)."""
    if config.ros and ros_episodes is None:
        raise ValueError("--ros runs the node graph: use `rvt-ros eval` (rvt_ros.ros.eval_client.main), not this module")
    if config.world == "maniskill":
        unknown = [t for t in config.tasks if t not in maniskill.TASKS]
        if unknown or config.wordings.startswith("held-out") or config.variations:
            raise ValueError(f"ManiSkill tasks are {maniskill.task_names()} (not {unknown}), with one variation and no held-out wordings yet")
    else:
        for t in config.tasks:
            registry.get_task(t)
            for v in config.variations or ():
                registry.get_task(t).check_variation(v)
    if config.command and len(config.tasks) != 1:
        raise ValueError("--command is a goal for one task: give exactly one --tasks (and its --variations)")
    ckpt_config, name = checkpoint_info(config)
    config = resolve_inference(config, ckpt_config)
    trained, source = training_seeds(ckpt_config)
    if trained is not None:
        overlap = seed_overlap(config, trained)
        if overlap:
            raise SeedOverlapError(f"evaluation seeds overlap the training seeds ({source}): {overlap[:10]}"
                                   f"{' ...' if len(overlap) > 10 else ''} ({len(overlap)} in all); choose --seeds past them")
        seed_check = f"disjoint from {len(trained)} training (task, seed) pairs from {source}"
    else:
        seed_check = f"unverified: {source}"
        log(f"warning: cannot check that the evaluation seeds are disjoint from the training seeds ({source})")
    scenes = config.scenes()
    seed_ranges = seed_registry.ranges_of(seed for _, _, seed, _ in scenes)
    if "test" in seed_ranges:
        log(f"seeds in the {seed_registry.TEST} range: report these results; tune nothing on them")
    cap = step_cap(config, ckpt_config)
    out = Path(config.out)
    out.mkdir(parents=True, exist_ok=True)
    wall0 = time.perf_counter()
    records: list[dict] = []
    ros_records: list[dict] = []
    env = pool = None
    try:
        if not config.ros or config.compare or config.baselines == "run":
            if config.workers > 1:
                pool = EpisodePool(config, ckpt_config, config.workers)
            else:
                env = make_world_env(config, ckpt_config, *scenes[0][:3])
        if not config.ros or config.compare:
            bar = None
            if progress:
                bar = tqdm(total=len(scenes), desc="episodes", unit="ep", dynamic_ncols=True, file=sys.stderr)

            def done(rec):
                records.append(rec)
                if bar is not None:
                    bar.update(1)
                    bar.set_postfix(task=rec["task"], success=f"{np.mean([r['success'] for r in records]):.2f}")
                else:
                    log(f"{rec['task']} v{rec['variation']} s{rec['seed']}: {'ok' if rec['success'] else 'FAIL'} "
                        f"({rec['steps']} keyframes) {rec['reason']}")

            if pool is not None:
                records[:] = pool.map("policy", scenes, on_done=done)  # back in scene order
            else:
                agent, _, _ = load_agent(config)
                for i, scene in enumerate(scenes):
                    done(run_policy_episode(env, agent, config, *scene, i))
            if bar is not None:
                bar.close()
        if config.ros:
            torch.set_num_threads(1)
            ros_records = ros_episodes(config, ckpt_config, scenes, cap, log=log)
        baselines = None
        if config.baselines == "run":
            baselines = run_baselines(config, env, scenes, out / "baselines.json", log=log, pool=pool)
        elif config.baselines != "none":
            saved = json.loads(Path(config.baselines).read_text())
            baselines = {tuple(json.loads(k)): v for k, v in saved["episodes"].items()}
    finally:
        if env is not None:
            env.close()
        if pool is not None:
            pool.close()
    main_records = ros_records if config.ros else records
    std_over = f"{config.repeats} repeats" if config.repeats > 1 else \
        f"{max(1, min(config.groups, config.episodes))} seed groups per task"
    rows = task_rows(main_records, baselines, config)
    inference = f", {config.test_time_shifts} shifted copies per decision" if config.test_time_shifts > 1 else ""
    inference += f", {config.precision}" if config.precision != "fp32" else ""
    words = f", command {config.command!r}" if config.command else ("" if config.wordings == "canonical" else f", {config.wordings} wordings")
    world = "" if config.world == "pybullet" else "ManiSkill3, "
    title = (f"rvt-ros eval: {name} ({world}{'ROS graph' if config.ros else 'in process'}, seeds {config.seed_start}.. ({', '.join(seed_ranges)}), "
             f"{cap} steps max{inference}{words})")
    summary = {
        "command": "rvt-ros eval",
        "config": asdict(config),
        "checkpoint": name,
        "training": {k: (ckpt_config.get("training") or {}).get(k) for k in ("step", "samples_seen", "seed")},
        "seed_check": seed_check,
        "seed_ranges": seed_ranges,  # rvt_ros.core.seeds: which registered ranges the scenes' seeds are in
        "max_steps": cap,
        "std_over": std_over,
        "rows": rows,
        "failures": failure_rows(main_records),
        "episodes": main_records,
        "wall_s": time.perf_counter() - wall0,
    }
    if config.ros and config.compare:
        summary["inprocess_episodes"] = records
        summary["agreement"] = agreement(ros_records, records)
    md = markdown(rows, title, std_over, summary["failures"])
    (out / "eval.md").write_text(md)
    (out / "eval.json").write_text(json.dumps(summary, indent=2, default=str))
    bar_chart(rows, out / "eval.png", title)
    summary["markdown"] = md
    return summary
