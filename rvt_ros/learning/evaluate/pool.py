"""--workers: episodes over spawned processes, each with its own simulator and the checkpoint loaded
once; records come back in scene order."""
from __future__ import annotations

from concurrent.futures import as_completed

from rvt_ros.learning.evaluate.baselines import baseline_episode
from rvt_ros.learning.evaluate.config import EvalConfig
from rvt_ros.learning.evaluate.episodes import camera_names, load_agent, make_world_env, run_policy_episode
from rvt_ros.learning.workers import spawn_pool

_WORKER: dict = {}


def _init_worker(config: EvalConfig) -> None:
    agent, ckpt_config, _ = load_agent(config)
    _WORKER.update(config=config, agent=agent, ckpt_config=ckpt_config, env=None)


def _worker_episode(kind: str, scene: tuple, index: int) -> dict:
    w = _WORKER
    if w["env"] is None:  # one simulator per worker, reset for every scene as in one process
        w["env"] = make_world_env(w["config"], w["ckpt_config"], *scene[:3])
    if kind == "policy":
        return run_policy_episode(w["env"], w["agent"], w["config"], *scene, index)
    return baseline_episode(w["env"], *scene[:3], world=w["config"].world)


class EpisodePool:
    """In-process episodes over `workers` spawned processes (1 torch thread each); each loads the
    checkpoint once and keeps one simulator. map() returns the results in the order of its scenes."""

    def __init__(self, config: EvalConfig, ckpt_config: dict, workers: int):
        self.cameras = camera_names(ckpt_config)
        self._pool = spawn_pool(workers, _init_worker, (config,))

    def map(self, kind: str, scenes: list[tuple], on_done=None) -> list[dict]:
        """kind "policy" (run_policy_episode) or "baseline" (baseline_episode); scenes (task, variation, seed, repeat)."""
        futures = {self._pool.submit(_worker_episode, kind, tuple(sc), i): i for i, sc in enumerate(scenes)}
        results: list = [None] * len(scenes)
        for f in as_completed(futures):
            results[futures[f]] = f.result()
            if on_done is not None:
                on_done(results[futures[f]])
        return results

    def close(self) -> None:
        self._pool.shutdown(wait=True, cancel_futures=True)
