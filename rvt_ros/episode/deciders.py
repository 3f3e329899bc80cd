"""The deciders of an episode (rvt_ros.episode.loop.Decider): the RVT policy, the task's scripted
expert, and a replay of fixed keyframes (the non-learning baseline). Each turns an Observation, the
command and proprio into one Decision (a keyframe)."""
from __future__ import annotations

import numpy as np

from rvt_ros.core.limits import MAX_STEPS
from rvt_ros.episode.loop import DeciderDone, Decision, Observation
from rvt_ros.policy.proprio import ProprioSpec
from rvt_ros.sim import tasks


class AgentDecider:
    """The RVT policy: rvt_ros.policy.agent.Agent. Acts on obs.views when given, else on the cloud."""

    source = "policy"

    def __init__(self, agent):
        self.agent = agent

    @property
    def max_steps(self) -> int:
        return int(self.agent.max_steps)

    @property
    def proprio(self) -> ProprioSpec:
        """The checkpoint's proprio definition: the step encoding must match training, whatever
        step cap an evaluation sets."""
        return self.agent.proprio

    def reset(self, command: str) -> None:
        pass

    def decide(self, obs: Observation, command: str, proprio: np.ndarray, step: int) -> Decision:
        if obs.views is not None:
            a = self.agent.act_views(obs.views, command, proprio)
        else:
            if obs.points is None or len(obs.points) == 0:
                raise ValueError("the observation has no points inside the workspace")
            a = self.agent.act(obs.points, obs.colors, command, proprio)
        return Decision(
            np.asarray(a.position, dtype=float), np.asarray(a.quaternion, dtype=float), bool(a.gripper_open),
            bool(a.ignore_collisions), {"confidence": float(a.confidence)},
        )


class ExpertDecider:
    """The task's scripted expert, one keyframe per step. The plan is made from the true state of
    the first observation (obs.task_scene, obs.object_state) and replayed step by step: each
    keyframe is still decided at (and stamped with) a fresh observation, as the policy's are.

    recovery_seed: a recovery demonstration instead (generate --recovery). When a plan is done and
    the task is not solved (the runner ends an episode on success), the expert plans again from the
    state it left, up to `plans` plans in all. Each plan but the last is Task.perturbed_expert's
    with probability `miss_share` (drawn with this seed), so an episode may miss several times
    in a row and the recoveries do not all start at one step. A perturbed keyframe carries
    "perturbed": true into its action."""

    source = "expert"
    max_steps = MAX_STEPS

    def __init__(self, recovery_seed: int | None = None, plans: int = 4, miss_share: float = 0.75):
        self.recovery_seed, self.plans, self.miss_share = recovery_seed, int(plans), float(miss_share)
        self.reset("")

    def reset(self, command: str) -> None:
        self.plan: list | None = None
        self.made = 0  # plans made this episode
        self.rng = np.random.default_rng(self.recovery_seed) if self.recovery_seed is not None else None

    def _make_plan(self, obs: Observation) -> list:
        if obs.task_scene is None or obs.object_state is None:
            raise ValueError("the expert needs the true scene and state (a simulated episode)")
        task = tasks.get_task(obs.task_scene.task)
        self.made += 1
        if self.recovery_seed is not None and self.made < self.plans and self.rng.random() < self.miss_share:
            return task.perturbed_expert(obs.task_scene, obs.object_state, self.rng)
        return task.expert(obs.task_scene, obs.object_state)

    def decide(self, obs: Observation, command: str, proprio: np.ndarray, step: int) -> Decision:
        if self.plan is None:
            self.plan = self._make_plan(obs)
        if step >= len(self.plan) and self.recovery_seed is not None and self.made < self.plans:
            self.plan = self.plan + self._make_plan(obs)
        if step >= len(self.plan):
            raise DeciderDone(f"the expert's {len(self.plan)} keyframes are done")
        k = self.plan[step]
        extra = {"name": k.name} | ({"perturbed": True} if k.perturbed else {})
        return Decision(np.asarray(k.position, float), np.asarray(k.quaternion, float), bool(k.gripper_open),
                        bool(k.ignore_collisions), extra)


class ReplayDecider:
    """Replays a fixed keyframe list (rvt_ros.sim.tasks.Keyframe), ignoring every observation."""

    source = "replay"
    max_steps = MAX_STEPS

    def __init__(self, keyframes):
        self.keyframes = list(keyframes)

    def reset(self, command: str) -> None:
        pass

    def decide(self, obs, command, proprio, step):
        if step >= len(self.keyframes):
            raise DeciderDone(f"the replayed {len(self.keyframes)} keyframes are done")
        k = self.keyframes[step]
        return Decision(np.asarray(k.position, float), np.asarray(k.quaternion, float), bool(k.gripper_open),
                        bool(k.ignore_collisions), {"name": k.name})
