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
--command TEXT (one task), or --paraphrases (the scene's other descriptions, in turn).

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
"""
from __future__ import annotations

import argparse
import json
import multiprocessing as mp
import re
import sys
import textwrap
import time
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import asdict, dataclass, replace
from pathlib import Path

import numpy as np
import torch
import yaml
from matplotlib.figure import Figure
from scipy.spatial.transform import Rotation
from tqdm import tqdm

from rvt_ros.data.bag import EPISODE_KEY, find_bags
from rvt_ros.episode.deciders import AgentDecider
from rvt_ros.episode.loop import EpisodeRunner, failure_kind
from rvt_ros.episode.sim_env import SimEnv, SimEnvConfig
from rvt_ros.learning import experts
from rvt_ros.perception.render import OrthoRenderer
from rvt_ros.policy import checkpoint
from rvt_ros.policy.agent import Agent
from rvt_ros.policy.checkpoint import read_config, test_time_shifts
from rvt_ros.sim import tasks
from rvt_ros.sim import tasks as registry
from rvt_ros.sim.camera import CAMERA_NAMES
from rvt_ros.sim.tasks import variation_for_seed

MAX_STEPS = 25
DEFAULT_SEED_START = 100_000
_BAG_NAME = re.compile(r"^(?P<task>.+)_v(?P<variation>\d+)_s(?P<seed>\d+)_t[\d.]+(_\d+)?$")


@dataclass
class EvalConfig:
    """See the module docstring. checkpoint: folder (None with allow_untrained: a random cpu-preset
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

    def scenes(self) -> list[tuple[str, int, int, int]]:
        """[(task, variation, seed, repeat)] in evaluation order."""
        out = []
        for t in self.tasks:
            for r in range(self.repeats):
                for k in range(self.episodes):
                    seed = self.seed_start + r * self.episodes + k
                    out.append((t, self.variation_for(t, seed), seed, r))
        return out


# ----------------------------------------------------------------------------------------------
# Training seeds


def bag_episode(bag: Path) -> tuple[str, int, int] | None:
    """(task, variation, seed) of a bag folder: its metadata.yaml episode record, else its name."""
    meta = bag / "metadata.yaml"
    if meta.exists():
        try:
            info = yaml.safe_load(meta.read_text())["rosbag2_bagfile_information"]
            ep = json.loads((info.get("custom_data") or {}).get(EPISODE_KEY, "null") or "null")
            if ep:
                return str(ep["task"]), int(ep["variation"]), int(ep["seed"])
        except Exception:  # noqa: BLE001 - fall back to the name
            pass
    m = _BAG_NAME.match(bag.name)
    return (m["task"], int(m["variation"]), int(m["seed"])) if m else None


def training_seeds(checkpoint_config: dict) -> tuple[set[tuple[str, int]] | None, str]:
    """{(task, seed)} the checkpoint was trained on, and where that came from; (None, why) when unknown."""
    training = checkpoint_config.get("training") or {}
    data = training.get("data") or {}
    pairs: set[tuple[str, int]] = set()
    listed = data.get("episodes") or training.get("episodes")
    if listed:
        for e in listed:
            pairs.add((str(e["task"]), int(e["seed"])))
        return pairs, "checkpoint training.data.episodes"
    seeds = training.get("seeds") or data.get("seeds")
    if isinstance(seeds, dict):
        for t, ss in seeds.items():
            pairs.update((str(t), int(s)) for s in ss)
        return pairs, "checkpoint training.seeds"
    roots = data.get("data") or []
    if isinstance(roots, str):
        roots = [roots]
    if not roots:
        return None, "the checkpoint has no training data record"

    missing = []
    for root in roots:
        try:
            bags = find_bags(root)
        except FileNotFoundError:
            missing.append(str(root))
            continue
        for b in bags:
            ep = bag_episode(b)
            if ep is not None:
                pairs.add((ep[0], ep[2]))
    if missing and not pairs:
        return None, f"the training data {missing} is not here"
    return pairs, "the training bags" + (f" (missing: {missing})" if missing else "")


def seed_overlap(config: EvalConfig, trained: set[tuple[str, int]]) -> list[tuple[str, int]]:
    return sorted({(t, s) for t, _, s, _ in config.scenes()} & trained)


# ----------------------------------------------------------------------------------------------
# Agent and environment


def checkpoint_info(config: EvalConfig) -> tuple[dict, str]:
    """-> (checkpoint config dict, name) without building the model: the main process of --workers
    and of --ros runs no in-process episode itself."""
    if config.checkpoint:
        return read_config(config.checkpoint), str(config.checkpoint)
    _, ckpt_config, name = load_agent(config)  # an untrained cpu-preset model is cheap
    return ckpt_config, name


def load_agent(config: EvalConfig):
    """-> (Agent, checkpoint config dict, name)."""
    if config.checkpoint:
        agent = Agent.from_checkpoint(config.checkpoint, precision=config.precision, test_time_shifts=config.test_time_shifts)
        return agent, agent.checkpoint.config, str(config.checkpoint)
    if not config.allow_untrained:
        raise ValueError("no --checkpoint (use --allow-untrained for an interface test with a random model)")
    agent = Agent.untrained("cpu", precision=config.precision, seed=config.untrained_seed, test_time_shifts=config.test_time_shifts or 1)
    return agent, agent.checkpoint.config, f"untrained (cpu preset, seed {config.untrained_seed})"


def camera_names(checkpoint_config: dict) -> tuple[str, ...]:
    """The checkpoint's cameras, or the simulator's if it lists none."""
    return checkpoint.camera_names(checkpoint_config) or tuple(CAMERA_NAMES)


def make_env(config: EvalConfig, checkpoint_config: dict, task: str, variation: int, seed: int):
    workspace = OrthoRenderer.from_config(checkpoint_config["renderer"]).workspace  # the cube the model sees
    cfg = SimEnvConfig(cameras=camera_names(checkpoint_config), width=config.camera_size, height=config.camera_size,
                       workspace=workspace)
    env = SimEnv(task, variation, seed, cfg)
    env.executor.warm_up()
    return env


def step_cap(config: EvalConfig, checkpoint_config: dict) -> int:
    return max(1, min(MAX_STEPS, int(config.max_steps), int(checkpoint_config["max_steps"])))


def episode_command(config: EvalConfig, env, index: int) -> str:
    if config.command:
        return config.command
    descriptions = list(env.scene.task.descriptions)
    if config.paraphrases and len(descriptions) > 1:
        return descriptions[1 + index % (len(descriptions) - 1)]
    return descriptions[0]


def first_action(steps) -> dict | None:
    if not steps:
        return None
    a = steps[0]["action"] if isinstance(steps[0], dict) else steps[0].action
    return {k: a[k] for k in ("position", "quaternion", "gripper_open", "ignore_collisions", "observation_stamp") if k in a}


def keyframes(steps: list[dict]) -> list[dict]:
    """Each decided step in short, so a failed episode can be read back from eval.json: position (m,
    rounded to mm), quaternion (x, y, z, w), gripper_open, ignore_collisions, the policy's confidence."""
    return [{"position": [round(float(v), 3) for v in s["action"]["position"]],
             "quaternion": [round(float(v), 3) for v in s["action"]["quaternion"]],
             "gripper_open": bool(s["action"]["gripper_open"]), "ignore_collisions": bool(s["action"]["ignore_collisions"]),
             "confidence": s["action"].get("confidence")} for s in steps]


def run_policy_episode(env, agent, config: EvalConfig, task: str, variation: int, seed: int, repeat: int, index: int,
                       decider=None) -> dict:
    """One in-process episode -> its record (JSON-able). decider: default AgentDecider(agent); another
    Decider (e.g. one that hands over from the expert) runs under the same step cap and encoding."""
    wall0 = time.perf_counter()
    env.reset(task, variation, seed)
    command = episode_command(config, env, index)
    cap = step_cap(config, agent.checkpoint.config)
    holder = {}
    # max_steps stays the checkpoint's (its proprio's step encoding); a smaller cap stops the loop
    runner = EpisodeRunner(env, decider or AgentDecider(agent), max_steps=int(agent.max_steps),
                           should_stop=lambda: holder["r"].loop is not None and holder["r"].loop.step >= cap)
    holder["r"] = runner
    t0 = env.time_s
    result = runner.run(command)
    reason = result.reason
    if result.outcome == "stopped" and len(result.steps) >= cap:
        reason = f"max_steps: {cap} keyframes without success"
    steps = [s.to_dict() for s in result.steps]
    return {
        "task": task, "variation": variation, "seed": seed, "repeat": repeat, "mode": "inprocess", "command": command,
        "success": bool(result.success), "outcome": "succeeded" if result.success else "failed", "reason": reason,
        "steps": len(steps), "first_action": first_action(steps), "keyframes": keyframes(steps),
        # where the props ended ("<body>/<joint>": m or rad), e.g. which drawer was opened
        "object_joints": {k: round(float(v), 4) for k, v in env.scene.object_state().joints.items()},
        "sim_s": env.time_s - t0, "wall_s": time.perf_counter() - wall0,
        "decision_latency_s": float(np.mean([s["decision_latency_s"] for s in steps])) if steps else None,
    }


# ----------------------------------------------------------------------------------------------
# Baselines


def replay_seed(seed: int, num_variations: int) -> int:
    """Another seed of the same variation (another layout, the same goal) whose expert keyframes
    the replay baseline plays back; the formula of rvt_ros.learning.experts.table."""
    return seed + num_variations * (1 + (seed * 7919) % 5)


def baseline_episode(env, task: str, variation: int, seed: int) -> dict:
    """The scripted expert and the replay baseline on one scene -> {"expert": bool, "replay": bool, reasons}."""
    n_var = tasks.get_task(task).num_variations()
    e = experts.run_episode(task, variation, seed, env=env)
    r = experts.run_episode(task, variation, seed, replay_seed=replay_seed(seed, n_var), env=env)
    return {"task": task, "variation": variation, "seed": seed, "expert": bool(e.success), "replay": bool(r.success),
            "expert_reason": e.reason, "replay_reason": r.reason}


def run_baselines(config: EvalConfig, env, scenes, cache_path: Path | None, log=print, pool=None) -> dict:
    """{(task, variation, seed): {"expert": bool, "replay": bool}} on `scenes`, with a JSON cache;
    the missing episodes run in `pool` (an EpisodePool) when given, else in `env`."""
    cameras = pool.cameras if pool is not None else list(env.config.cameras)
    key = {"cameras": list(cameras), "size": config.camera_size}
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
            done(baseline_episode(env, *k))
    return {(t, v, s): cache[(t, v, s)] for t, v, s, _ in scenes}


# ----------------------------------------------------------------------------------------------
# Worker processes (--workers)

_WORKER: dict = {}


def _init_worker(config: EvalConfig) -> None:
    torch.set_num_threads(1)
    agent, ckpt_config, _ = load_agent(config)
    _WORKER.update(config=config, agent=agent, ckpt_config=ckpt_config, env=None)


def _worker_episode(kind: str, scene: tuple, index: int) -> dict:
    w = _WORKER
    if w["env"] is None:  # one simulator per worker, reset for every scene as in one process
        w["env"] = make_env(w["config"], w["ckpt_config"], *scene[:3])
    if kind == "policy":
        return run_policy_episode(w["env"], w["agent"], w["config"], *scene, index)
    return baseline_episode(w["env"], *scene[:3])


class EpisodePool:
    """In-process episodes over `workers` spawned processes (1 torch thread each); each loads the
    checkpoint once and keeps one simulator. map() returns the results in the order of its scenes."""

    def __init__(self, config: EvalConfig, ckpt_config: dict, workers: int):
        self.cameras = camera_names(ckpt_config)
        self._pool = ProcessPoolExecutor(max_workers=workers, mp_context=mp.get_context("spawn"),
                                         initializer=_init_worker, initargs=(config,))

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


# ----------------------------------------------------------------------------------------------
# Tables


def group_rates(records: list[dict], config: EvalConfig) -> list[float]:
    """Success rates of the std's groups: the repeats (R > 1), else `groups` consecutive seed groups."""
    if not records:
        return []
    if config.repeats > 1:
        return [float(np.mean([r["success"] for r in records if r["repeat"] == k])) for k in range(config.repeats)]
    ordered = sorted(records, key=lambda r: r["seed"])
    g = max(1, min(int(config.groups), len(ordered)))
    return [float(np.mean([r["success"] for r in part])) for part in np.array_split(np.array(ordered, dtype=object), g)]


def task_rows(records: list[dict], baselines: dict | None, config: EvalConfig) -> list[dict]:
    rows = []
    per_group = []
    for task in config.tasks:
        mine = [r for r in records if r["task"] == task]
        rates = group_rates(mine, config)
        per_group.append(rates)
        row = {"task": task, "episodes": len(mine), "success": float(np.mean([r["success"] for r in mine])) if mine else None,
               "std": float(np.std(rates)) if rates else None, "mean_steps": float(np.mean([r["steps"] for r in mine])) if mine else None}
        if baselines is not None:
            for name in ("expert", "replay"):
                vals = [baselines[(r["task"], r["variation"], r["seed"])][name] for r in mine if (r["task"], r["variation"], r["seed"]) in baselines]
                row[name] = float(np.mean(vals)) if vals else None
                grouped = group_rates([{**r, "success": baselines[(r["task"], r["variation"], r["seed"])][name]} for r in mine
                                       if (r["task"], r["variation"], r["seed"]) in baselines], config)
                row[f"{name}_std"] = float(np.std(grouped)) if grouped else None
        rows.append(row)
    if rows and all(r["success"] is not None for r in rows):
        n = min(len(p) for p in per_group)
        overall = [float(np.mean([p[k] for p in per_group])) for k in range(n)]
        mean = {"task": "mean", "episodes": sum(r["episodes"] for r in rows), "success": float(np.mean([r["success"] for r in rows])),
                "std": float(np.std(overall)) if overall else None, "mean_steps": float(np.mean([r["mean_steps"] for r in rows]))}
        if baselines is not None:
            for name in ("expert", "replay"):
                vals = [r[name] for r in rows if r.get(name) is not None]
                mean[name] = float(np.mean(vals)) if vals else None
                stds = [r[f"{name}_std"] for r in rows if r.get(f"{name}_std") is not None]
                mean[f"{name}_std"] = float(np.mean(stds)) if stds else None
        rows.append(mean)
    return rows


def failure_rows(records: list[dict]) -> list[dict]:
    """The failed episodes grouped by the kind of their end reason (episode.failure_kind), most
    frequent first: [{"reason", "episodes", "tasks": {task: count}}]."""
    groups: dict[str, dict[str, int]] = {}
    for r in records:
        if not r["success"]:
            tasks = groups.setdefault(failure_kind(r["reason"] or ""), {})
            tasks[r["task"]] = tasks.get(r["task"], 0) + 1
    rows = [{"reason": k, "episodes": sum(t.values()), "tasks": dict(sorted(t.items(), key=lambda kv: -kv[1]))} for k, t in groups.items()]
    return sorted(rows, key=lambda r: -r["episodes"])


def markdown(rows: list[dict], title: str, std_over: str, failures: list[dict] = ()) -> str:
    has_base = any("expert" in r for r in rows)
    head = "| task | episodes | policy success | " + ("expert | replay baseline | " if has_base else "") + "mean keyframes |"
    lines = [f"## {title}", "", f"success as mean ± std over {std_over}", "", head, "|" + "---|" * (head.count("|") - 1)]
    pct = lambda m, s: "-" if m is None else f"{100 * m:.0f}% ± {100 * (s or 0):.0f}"  # noqa: E731
    for r in rows:
        cells = [r["task"] if r["task"] != "mean" else "**mean**", str(r["episodes"]), pct(r["success"], r["std"])]
        if has_base:
            cells += [pct(r.get("expert"), r.get("expert_std")), pct(r.get("replay"), r.get("replay_std"))]
        cells.append("-" if r["mean_steps"] is None else f"{r['mean_steps']:.1f}")
        lines.append("| " + " | ".join(cells) + " |")
    if failures:
        lines += ["", "why the failed episodes ended", "", "| reason | episodes | tasks |", "|---|---|---|"]
        for f in failures:
            tasks = ", ".join(f"{t} {n}" for t, n in f["tasks"].items())
            lines.append(f"| {f['reason'].replace('|', '/')} | {f['episodes']} | {tasks} |")
    return "\n".join(lines) + "\n"


def bar_chart(rows: list[dict], path: Path, title: str) -> Path:
    names = [r["task"] for r in rows]
    series = [("policy", "success", "std", "tab:blue")]
    if any("expert" in r for r in rows):
        series += [("scripted expert", "expert", "expert_std", "tab:green"), ("replay baseline", "replay", "replay_std", "tab:gray")]
    x = np.arange(len(names))
    w = 0.8 / len(series)
    fig = Figure(figsize=(max(6, 1.2 * len(names) + 2), 4))
    ax = fig.subplots()
    for k, (label, key, std, color) in enumerate(series):
        vals = [100 * (r.get(key) or 0) for r in rows]
        errs = [100 * (r.get(std) or 0) for r in rows]
        ax.bar(x + (k - (len(series) - 1) / 2) * w, vals, w, yerr=errs, capsize=2, label=label, color=color)
    ax.set_xticks(x)
    ax.set_xticklabels(names, rotation=30, ha="right")
    ax.set_ylim(0, 105)
    ax.set_ylabel("success (%)")

    ax.set_title("\n".join(textwrap.wrap(title, 70)), fontsize=9)
    ax.legend(loc="upper right", fontsize=8)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=90)
    return path


def agreement(a: list[dict], b: list[dict]) -> dict:
    """How far the first actions of the same scenes are apart in two lists of records, and how often the outcomes agree."""
    by = {(r["task"], r["variation"], r["seed"]): r for r in b}
    rows = []
    for r in a:
        o = by.get((r["task"], r["variation"], r["seed"]))
        if o is None or not r["first_action"] or not o["first_action"]:
            continue
        fa, fb = r["first_action"], o["first_action"]
        dq = Rotation.from_quat(fa["quaternion"]).inv() * Rotation.from_quat(fb["quaternion"])
        rows.append({"task": r["task"], "seed": r["seed"],
                     "position_m": float(np.linalg.norm(np.subtract(fa["position"], fb["position"]))),
                     "rotation_deg": float(np.degrees(dq.magnitude())),
                     "gripper_same": fa["gripper_open"] == fb["gripper_open"],
                     "collision_same": fa["ignore_collisions"] == fb["ignore_collisions"],
                     "outcome_same": r["success"] == o["success"]})
    return {
        "episodes": rows,
        "max_position_m": max((x["position_m"] for x in rows), default=None),
        "max_rotation_deg": max((x["rotation_deg"] for x in rows), default=None),
        "first_action_flags_agree": float(np.mean([x["gripper_same"] and x["collision_same"] for x in rows])) if rows else None,
        "outcome_agreement": float(np.mean([x["outcome_same"] for x in rows])) if rows else None,
    }


# ----------------------------------------------------------------------------------------------
# A run


def evaluate(config: EvalConfig, log=print, progress: bool = True, ros_episodes=None) -> dict:
    """Run the evaluation of `config`; writes eval.json / eval.md / eval.png into config.out; returns the summary.
    ros_episodes: the ROS layer's runner of scenes through the node graph, needed for config.ros
    (rvt_ros.ros.eval_client.run_ros_episodes; the ROS layer passes it, this layer never imports it)."""
    if config.ros and ros_episodes is None:
        raise ValueError("--ros runs the node graph: use `rvt-ros eval` (rvt_ros.ros.eval_client.main), not this module")


    for t in config.tasks:
        registry.get_task(t)
        for v in config.variations or ():
            registry.get_task(t).check_variation(v)
    if config.command and len(config.tasks) != 1:
        raise ValueError("--command is a goal for one task: give exactly one --tasks (and its --variations)")
    ckpt_config, name = checkpoint_info(config)
    config = resolve_test_time_shifts(config, ckpt_config)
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
                env = make_env(config, ckpt_config, *scenes[0][:3])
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
    shifts = f", {config.test_time_shifts} shifted copies per decision" if config.test_time_shifts > 1 else ""
    title = f"rvt-ros eval: {name} ({'ROS graph' if config.ros else 'in process'}, seeds {config.seed_start}.., {cap} steps max{shifts})"
    summary = {
        "command": "rvt-ros eval",
        "config": asdict(config),
        "checkpoint": name,
        "training": {k: (ckpt_config.get("training") or {}).get(k) for k in ("step", "samples_seen", "seed")},
        "seed_check": seed_check,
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


class SeedOverlapError(ValueError):
    """Evaluation seeds that the checkpoint was trained on."""


# ----------------------------------------------------------------------------------------------
# Curve


def run_checkpoints(run_dir) -> list[Path]:
    """The intermediate checkpoints of a training run, by step (RUN_DIR/checkpoints/step_*)."""
    run_dir = Path(run_dir)
    found = sorted(p for p in (run_dir / "checkpoints").glob("step_*") if (p / "config.json").exists())
    if not found and (run_dir / "checkpoint" / "config.json").exists():
        found = [run_dir / "checkpoint"]
    return found


#: EvalConfig fields that do not decide the policy's outcomes: where they ran and what they are
#: compared with (the checkpoint is compared after resolving symlinks). Every other field must match,
#: so a field added later counts until it is listed here.
_NOT_OUTCOME_FIELDS = ("checkpoint", "baselines", "out", "compare", "ros_timeout_s", "workers")


#: How an evaluation ran before its summary recorded these fields.
_RAN_BEFORE_THE_FIELD = {"test_time_shifts": 1}


def resolve_test_time_shifts(config: EvalConfig, checkpoint_config: dict) -> EvalConfig:
    """config with test_time_shifts set: None becomes the checkpoint config's (1 for an untrained model)."""
    if config.test_time_shifts is not None:
        return config

    return replace(config, test_time_shifts=test_time_shifts(checkpoint_config))


def finished_evaluation(config: EvalConfig) -> dict | None:
    """The summary in config.out/eval.json if it evaluated the same checkpoint (after symlinks) on the
    same scenes in the same way, else None; so that an interrupted or extended curve resumes."""
    path = Path(config.out) / "eval.json"
    if not path.exists() or config.checkpoint is None:
        return None
    try:
        summary = json.loads(path.read_text())
        done = summary["config"]
    except (ValueError, KeyError):
        return None
    if done.get("checkpoint") is None or Path(done["checkpoint"]).resolve() != Path(config.checkpoint).resolve():
        return None

    mine = asdict(resolve_test_time_shifts(config, read_config(config.checkpoint)))
    return summary if all(done.get(k, _RAN_BEFORE_THE_FIELD.get(k)) == v for k, v in mine.items() if k not in _NOT_OUTCOME_FIELDS) else None


def curve(config: EvalConfig, run_dir, log=print, progress: bool = True) -> dict:
    """Evaluate every intermediate checkpoint of run_dir with `config` -> curve.json + curve.png in config.out.
    A checkpoint whose evaluation is already in config.out/<step_*> (finished_evaluation) is not run again."""
    ckpts = run_checkpoints(run_dir)
    if not ckpts:
        raise FileNotFoundError(f"{run_dir}: no checkpoints/step_* (nor checkpoint/)")
    out = Path(config.out)
    points = []
    for k, ck in enumerate(ckpts):
        meta = json.loads((ck / "config.json").read_text()).get("training") or {}
        sub = EvalConfig(**{**asdict(config), "checkpoint": str(ck), "out": str(out / ck.name)})
        # the baselines do not depend on the checkpoint: run them once, reuse them after
        sub.baselines = config.baselines if k == 0 or config.baselines != "run" else str(out / ckpts[0].name / "baselines.json")
        log(f"curve: {ck} (step {meta.get('step')}, {meta.get('samples_seen')} samples)")
        s = finished_evaluation(sub)
        if s is None:
            s = evaluate(sub, log=log, progress=progress)
        else:
            log(f"curve: {Path(sub.out) / 'eval.json'} already evaluates these scenes with {ck.name}: reused")
        mean = next(r for r in s["rows"] if r["task"] == "mean") if len(config.tasks) > 1 else s["rows"][0]
        points.append({"checkpoint": str(ck), "step": meta.get("step"), "samples_seen": meta.get("samples_seen"),
                       "success": mean["success"], "std": mean["std"], "expert": mean.get("expert"), "replay": mean.get("replay"),
                       "per_task": {r["task"]: r["success"] for r in s["rows"] if r["task"] != "mean"}})
    xs = [p["samples_seen"] if p["samples_seen"] is not None else p["step"] or 0 for p in points]
    fig = Figure(figsize=(6, 4))
    ax = fig.subplots()
    ax.errorbar(xs, [100 * p["success"] for p in points], yerr=[100 * (p["std"] or 0) for p in points], marker="o", label="policy (mean over tasks)")
    for key, color, label in (("expert", "tab:green", "scripted expert"), ("replay", "tab:gray", "replay baseline")):
        vals = [p[key] for p in points if p.get(key) is not None]
        if vals:
            ax.axhline(100 * float(np.mean(vals)), color=color, linestyle="--", label=label)
    ax.set_xlabel("training samples seen")
    ax.set_ylabel("success (%)")
    ax.set_ylim(0, 105)
    ax.set_title(f"success vs training samples: {Path(run_dir).name}")
    ax.legend(fontsize=8)
    fig.tight_layout()
    out.mkdir(parents=True, exist_ok=True)
    fig.savefig(out / "curve.png", dpi=90)
    result = {"run": str(run_dir), "points": points, "config": asdict(config)}
    (out / "curve.json").write_text(json.dumps(result, indent=2, default=str))
    return result


# ----------------------------------------------------------------------------------------------
# CLI


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="rvt-ros eval", description=__doc__.split("\n\n")[0],
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--checkpoint", help="checkpoint folder (rvt_ros.policy.checkpoint)")
    p.add_argument("--curve", metavar="RUN_DIR", help="evaluate every intermediate checkpoint of a training run instead")
    p.add_argument("--tasks", nargs="+", default=["all"], help="task names or 'all' (default)")
    p.add_argument("--episodes", type=int, default=25, help="episodes per task and repeat (default 25)")
    p.add_argument("--seeds", type=int, default=DEFAULT_SEED_START, metavar="S",
                   help=f"first seed (default {DEFAULT_SEED_START}); must not overlap the training seeds")
    p.add_argument("--repeats", type=int, default=1, help="repeats, each a fresh block of --episodes seeds (default 1)")
    p.add_argument("--groups", type=int, default=5, help="seed groups for the std when --repeats is 1 (default 5)")
    p.add_argument("--max-steps", type=int, default=MAX_STEPS, help=f"keyframes per episode at most (<= {MAX_STEPS})")
    p.add_argument("--variations", type=int, nargs="+", help="variations (default: all; variation = list[seed %% len])")
    p.add_argument("--command", help="evaluate with this free-text command (one task)")
    p.add_argument("--paraphrases", action="store_true", help="use the scenes' paraphrased descriptions instead of the canonical one")
    p.add_argument("--allow-untrained", action="store_true", help="without --checkpoint: a random cpu-preset model (fixed seed)")
    p.add_argument("--baselines", default="run", help="'run' (expert + replay on the same scenes), 'none', or a baselines.json")
    p.add_argument("--camera-size", type=int, default=128, help="simulated camera width = height, px (default 128)")
    p.add_argument("--precision", default="fp32", choices=["fp32", "bf16"])
    p.add_argument("--test-time-shifts", type=int, metavar="K",
                   help="decide from K copies of the scene moved over the patch grid (default: the checkpoint's; 1 = the views alone)")
    p.add_argument("--threads", type=int, help="torch threads (default: torch's)")
    p.add_argument("--workers", type=int, default=1, help="processes for the in-process episodes and baselines, each with "
                   "its own simulator and 1 torch thread (default 1)")
    p.add_argument("--ros", action="store_true", help="run the episodes through the ROS node graph")
    p.add_argument("--compare", action="store_true", help="with --ros: also in process, and report the agreement")
    p.add_argument("--out", default="eval", help="output folder (default eval/)")
    p.add_argument("--no-progress", action="store_true")
    return p


def main(argv: list[str] | None = None, ros_episodes=None) -> int:
    """`rvt-ros eval` in process; ros_episodes (see evaluate()) comes from the ROS layer's entry point."""
    p = build_parser()
    a = p.parse_args(argv)
    if a.threads:
        torch.set_num_threads(a.threads)
    names = list(registry.task_names()) if a.tasks == ["all"] else list(a.tasks)
    if not (a.checkpoint or a.curve or a.allow_untrained):
        p.error("give --checkpoint DIR, --curve RUN_DIR, or --allow-untrained")
    if a.episodes < 1 or a.repeats < 1 or a.groups < 1 or a.workers < 1 or not 1 <= a.max_steps <= MAX_STEPS or a.seeds < 0:
        p.error(f"--episodes, --repeats, --groups, --workers must be >= 1, --max-steps in 1..{MAX_STEPS}, --seeds >= 0")
    if a.test_time_shifts is not None and a.test_time_shifts < 1:
        p.error("--test-time-shifts must be >= 1")
    config = EvalConfig(checkpoint=a.checkpoint, tasks=names, episodes=a.episodes, seed_start=a.seeds, repeats=a.repeats, groups=a.groups,
                        max_steps=a.max_steps, variations=a.variations, command=a.command, paraphrases=a.paraphrases,
                        allow_untrained=a.allow_untrained, baselines=a.baselines, camera_size=a.camera_size, precision=a.precision,
                        test_time_shifts=a.test_time_shifts, out=a.out, ros=a.ros, compare=a.compare, workers=a.workers)
    log = lambda m: print(m, flush=True)  # noqa: E731
    try:
        if a.curve:
            result = curve(config, a.curve, log=log, progress=not a.no_progress)
            for pt in result["points"]:
                print(f"step {pt['step']}: {pt['samples_seen']} samples: success {pt['success']:.2f} ± {pt['std'] or 0:.2f}")
            print(f"curve: {Path(a.out) / 'curve.png'}, {Path(a.out) / 'curve.json'}")
            return 0
        summary = evaluate(config, log=log, progress=not a.no_progress, ros_episodes=ros_episodes)
    except SeedOverlapError as e:
        print(f"rvt-ros eval: {e}", file=sys.stderr)
        return 2
    except (ValueError, FileNotFoundError) as e:
        print(f"rvt-ros eval: {e}", file=sys.stderr)
        return 2
    print(summary["markdown"])
    if "agreement" in summary:
        ag = summary["agreement"]
        print(f"ROS vs in process: first actions at most {ag['max_position_m']} m / {ag['max_rotation_deg']} deg apart, "
              f"flags agree {ag['first_action_flags_agree']}, outcomes agree {ag['outcome_agreement']}")
    print(f"seeds: {summary['seed_check']}")
    print(f"wrote {Path(a.out) / 'eval.md'}, eval.json, eval.png")
    return 0


if __name__ == "__main__":
    sys.exit(main())
