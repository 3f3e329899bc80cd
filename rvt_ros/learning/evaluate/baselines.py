"""The non-learning baselines on the same scenes: the scripted expert and the replay of another
seed's expert keyframes (rvt_ros.learning.experts), cached in baselines.json. In ManiSkill's world
the expert is its motion planner (its success in its own copy of the scene) and the replay plays
another seed's planner waypoints through our executor."""
from __future__ import annotations

import json
from pathlib import Path

from rvt_ros.episode.deciders import ReplayDecider
from rvt_ros.episode.loop import EpisodeRunner
from rvt_ros.learning import experts
from rvt_ros.learning.evaluate.config import EvalConfig
from rvt_ros.sim import tasks


def replay_seed(seed: int, num_variations: int) -> int:
    """Another seed of the same variation (another layout, the same goal) whose expert keyframes
    the replay baseline plays back; the formula of rvt_ros.learning.experts.table."""
    return seed + num_variations * (1 + (seed * 7919) % 5)


def maniskill_baseline_episode(env, task: str, seed: int) -> dict:
    """ManiSkill's planner and the replay of another seed's planner waypoints (poses by our FK,
    played through our executor) on one scene of env (a SimEnv over rvt_ros.sim.maniskill_process)."""
    planner = env.world.planned_motion(task, seed)
    other = env.world.planned_motion(task, replay_seed(seed, 1))
    keyframes = [tasks.Keyframe(*env.executor.ik.forward(q), is_open, name=f"waypoint {i}") for i, (q, is_open) in enumerate(other.waypoints())]
    env.reset(task, 0, seed)
    r = EpisodeRunner(env, ReplayDecider(keyframes)).run(env.description())
    return {"task": task, "variation": 0, "seed": seed, "expert": planner.planner_success, "replay": bool(r.success),
            "expert_reason": "ManiSkill's motion planner", "replay_reason": r.reason}


def baseline_episode(env, task: str, variation: int, seed: int, world: str = "pybullet") -> dict:
    """The scripted expert and the replay baseline on one scene -> {"expert": bool, "replay": bool, reasons}."""
    if world == "maniskill":
        return maniskill_baseline_episode(env, task, seed)
    n_var = tasks.get_task(task).num_variations()
    e = experts.run_episode(task, variation, seed, env=env)
    r = experts.run_episode(task, variation, seed, replay_seed=replay_seed(seed, n_var), env=env)
    return {"task": task, "variation": variation, "seed": seed, "expert": bool(e.success), "replay": bool(r.success),
            "expert_reason": e.reason, "replay_reason": r.reason}


def run_baselines(config: EvalConfig, env, scenes, cache_path: Path | None, log=print, pool=None) -> dict:
    """{(task, variation, seed): {"expert": bool, "replay": bool}} on `scenes`, with a JSON cache;
    the missing episodes run in `pool` (an EpisodePool) when given, else in `env`."""
    cameras = pool.cameras if pool is not None else list(env.config.cameras)
    key = {"cameras": list(cameras), "size": config.camera_size, **({"world": config.world} if config.world != "pybullet" else {})}
    cache = {}
    if cache_path is not None and cache_path.exists():
        try:
            saved = json.loads(cache_path.read_text())
            if saved.get("key") == key:
                cache = {tuple(json.loads(k)): v for k, v in saved["episodes"].items()}
        except (ValueError, KeyError):
            cache = {}
    missing = list(dict.fromkeys((t, v, s) for t, v, s, _ in scenes if (t, v, s) not in cache))

    def done(b):  # saved as each episode ends, so an interrupted run keeps what it did
        k = (b["task"], b["variation"], b["seed"])
        cache[k] = b
        log(f"baselines {k[0]} v{k[1]} s{k[2]}: expert {'ok' if b['expert'] else 'FAIL'}, replay {'ok' if b['replay'] else 'fail'}")
        if cache_path is not None:
            cache_path.parent.mkdir(parents=True, exist_ok=True)
            cache_path.write_text(json.dumps({"key": key, "episodes": {json.dumps(list(kk)): v for kk, v in cache.items()}}, indent=1))

    if pool is not None:
        pool.map("baseline", [(*k, 0) for k in missing], on_done=done)
    else:
        for k in missing:
            done(baseline_episode(env, *k, world=config.world))
    return {(t, v, s): cache[(t, v, s)] for t, v, s, _ in scenes}
