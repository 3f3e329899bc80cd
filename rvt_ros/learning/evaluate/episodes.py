"""One in-process evaluation episode: the agent and simulated environment a checkpoint needs, the
episode's command, and its JSON record."""
from __future__ import annotations

import functools
import time
from dataclasses import replace

import numpy as np

from rvt_ros.core.limits import MAX_STEPS
from rvt_ros.episode.deciders import AgentDecider
from rvt_ros.episode.loop import EpisodeRunner
from rvt_ros.episode.sim_env import SimEnv, SimEnvConfig, make_env
from rvt_ros.learning.evaluate.config import EvalConfig
from rvt_ros.learning.evaluate.record import EpisodeRecord
from rvt_ros.perception.render import OrthoRenderer
from rvt_ros.policy import checkpoint
from rvt_ros.policy.agent import Agent
from rvt_ros.policy.checkpoint import inference_precision, read_config, test_time_shifts
from rvt_ros.policy.grounding import Grounding, SceneObjects, checkpoint_grounding
from rvt_ros.policy.precision import resolve_precision
from rvt_ros.sim.camera import CAMERA_NAMES
from rvt_ros.sim.maniskill_process import ManiSkillProcess


def checkpoint_info(config: EvalConfig) -> tuple[dict, str]:
    """-> (checkpoint config dict, name) without building the model: the main process of --workers
    and of --ros runs no in-process episode itself."""
    if config.checkpoint:
        return read_config(config.checkpoint), str(config.checkpoint)
    _, ckpt_config, name = load_agent(config)  # an untrained cpu-preset model is cheap
    return ckpt_config, name


def load_agent(config: EvalConfig):
    """-> (Agent, checkpoint config dict, name)."""
    if not (config.checkpoint or config.allow_untrained):
        raise ValueError("no --checkpoint (use --allow-untrained for an interface test with a random model)")
    agent = Agent.load(config.checkpoint, config.precision, config.test_time_shifts, config.untrained_seed)
    name = str(config.checkpoint) if config.checkpoint else f"untrained (cpu preset, seed {config.untrained_seed})"
    return agent, agent.checkpoint.config, name


def camera_names(checkpoint_config: dict) -> tuple[str, ...]:
    """The checkpoint's cameras, or the simulator's if it lists none."""
    return checkpoint.camera_names(checkpoint_config) or tuple(CAMERA_NAMES)


def env_config(config: EvalConfig, checkpoint_config: dict) -> SimEnvConfig:
    """The simulator as the checkpoint was trained on it: its cameras, eval's image size, and the
    fusion crop of the cube the model sees."""
    workspace = OrthoRenderer.from_config(checkpoint_config["renderer"]).workspace
    return SimEnvConfig(cameras=camera_names(checkpoint_config), width=config.camera_size, height=config.camera_size,
                        workspace=workspace)


def make_world_env(config: EvalConfig, checkpoint_config: dict, task: str, variation: int, seed: int) -> SimEnv:
    """The in-process environment of config.world: the pybullet World, or a ManiSkill world in a
    process of its own environment (rvt_ros.sim.maniskill_process) behind the same SimEnv."""
    env_cfg = env_config(config, checkpoint_config)
    if config.world == "pybullet":
        return make_env(task, variation, seed, env_cfg)
    world = ManiSkillProcess(task, seed, env_cfg.cameras, env_cfg.width, env_cfg.height)
    env = SimEnv(task, variation, seed, env_cfg, world=world)
    env.executor.warm_up()
    return env


def step_cap(config: EvalConfig, checkpoint_config: dict) -> int:
    return max(1, min(MAX_STEPS, int(config.max_steps), int(checkpoint_config["max_steps"])))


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


@functools.cache
def command_check(agent) -> Grounding | None:
    """The agent's command check, built once per agent in a process (it encodes every trained wording)."""
    return checkpoint_grounding(agent)


def run_policy_episode(env, agent, config: EvalConfig, task: str, variation: int, seed: int, repeat: int, index: int,
                       decider=None) -> dict:
    """One in-process episode -> its record (EpisodeRecord.to_dict()). decider: default AgentDecider(agent); another
    Decider (e.g. one that hands over from the expert) runs under the same step cap and encoding."""
    wall0 = time.perf_counter()
    env.reset(task, variation, seed)
    command = config.command_for(task, env.scene.task.descriptions, index)
    grounding = command_check(agent) if config.refuse_ungrounded or config.nearest_trained_command else None
    refusal, acted_on = (grounding.interpret(command, SceneObjects.from_episode(env.episode()), config.refuse_ungrounded,
                                             config.nearest_trained_command) if grounding is not None else (None, command))
    if refusal:  # policy_node's refusal: nothing moves
        return EpisodeRecord(task, variation, seed, repeat, "inprocess", command, False, f"refused: {refusal}", 0, None,
                             time.perf_counter() - wall0, keyframes=[], object_joints={}, sim_s=0.0, acted_on=acted_on).to_dict()
    cap = step_cap(config, agent.checkpoint.config)
    holder = {}
    # max_steps stays the checkpoint's (its proprio's step encoding); a smaller cap stops the loop
    runner = EpisodeRunner(env, decider or AgentDecider(agent), max_steps=int(agent.max_steps),
                           should_stop=lambda: holder["r"].loop is not None and holder["r"].loop.step >= cap)
    holder["r"] = runner
    t0 = env.time_s
    result = runner.run(command, acted_on)
    reason = result.reason
    if result.outcome == "stopped" and len(result.steps) >= cap:
        reason = f"max_steps: {cap} keyframes without success"
    steps = [s.to_dict() for s in result.steps]
    return EpisodeRecord(
        task, variation, seed, repeat, "inprocess", command, bool(result.success), reason, len(steps), first_action(steps),
        time.perf_counter() - wall0, keyframes=keyframes(steps),
        object_joints={k: round(float(v), 4) for k, v in env.scene.object_state().joints.items()}, sim_s=env.time_s - t0,
        decision_latency_s=float(np.mean([s["decision_latency_s"] for s in steps])) if steps else None, acted_on=acted_on,
    ).to_dict()


def resolve_inference(config: EvalConfig, checkpoint_config: dict) -> EvalConfig:
    """config with the inference settings it runs with: test_time_shifts and precision None become the
    checkpoint config's (1 and fp32 for an untrained model), and precision "auto" this CPU's
    (policy.precision.resolve_precision), so that a summary says what ran."""
    shifts = test_time_shifts(checkpoint_config) if config.test_time_shifts is None else config.test_time_shifts
    precision = resolve_precision(config.precision or inference_precision(checkpoint_config), "cpu")
    return replace(config, test_time_shifts=shifts, precision=precision)
