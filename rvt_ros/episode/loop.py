"""One episode of keyframe control: observe, decide, execute, repeat (no ROS).

The loop logic is one state machine, `EpisodeLoop`, shared by the in-process runner
(`EpisodeRunner`, used by `rvt-ros generate` / `rvt-ros eval` over `rvt_ros.episode.sim_env.SimEnv`)
and by the ROS nodes (policy_node, expert_node), which feed it events as messages arrive:

    loop = EpisodeLoop(decider, command, max_steps=25, start_s=now)
    loop.observation_after          # an observation must be stamped strictly after this (s)
    action = loop.decide(obs, now)  # -> /rvt/action dict (or None: the loop finished)
    loop.executed(result, now)      # the executor's final status dict for that action
    loop.succeeded(now) / loop.stop(reason, now) / loop.fail(reason, now)
    loop.state                      # waiting_for_views | deciding | executing | succeeded | failed | stopped
    loop.records                    # [StepRecord], loop.outcome / loop.reason once finished

In one process:

    env = SimEnv("stack_blocks", variation=0, seed=3)
    result = EpisodeRunner(env, ExpertDecider()).run()            # the task's language goal
    result = EpisodeRunner(env, AgentDecider(agent)).run("stack 2 red blocks")
    result.success, result.outcome, result.reason, [r.to_dict() for r in result.steps]

Deciders are pluggable (rvt_ros.episode.deciders): `AgentDecider` (the RVT policy:
rvt_ros.policy.agent.Agent) and `ExpertDecider` (the task's scripted expert: one keyframe of Task.expert(...) per step, planned from
the true state of the first observation). Proprio follows rvt_ros.policy.proprio: gripper open =
the last *commanded* state (open at the start), the two finger positions, and k keyframes executed.
"""
from __future__ import annotations

import re
import time
import uuid
from dataclasses import asdict, dataclass, field
from typing import Any, Callable, Protocol

import numpy as np

from rvt_ros.core.limits import MAX_STEPS
from rvt_ros.policy.proprio import ProprioSpec

#: Loop states. The first three are "running"; the last three are final.
RUNNING_STATES = ("waiting_for_views", "deciding", "executing")
FINAL_STATES = ("succeeded", "failed", "stopped")


@dataclass
class Observation:
    """What a decider sees at one decision.

    stamp: s, the frame set's stamp (its oldest image). fingers_m (2,): finger joint positions, m.
    points (N, 3) float32 m in panda_link0 and colors (N, 3) in [0, 1]: the fused cloud, or None;
    views (V, 7, S, S): already rendered virtual views (policy_node), or None.
    task_scene / object_state: the true scene and state (rvt_ros.sim.tasks TaskScene /
    ObjectState) at `stamp`, for scripted experts; None for a real robot.
    success: the task's success predicate at `stamp`, when known.
    """

    stamp: float
    fingers_m: np.ndarray
    points: np.ndarray | None = None
    colors: np.ndarray | None = None
    views: Any = None
    task_scene: Any = None
    object_state: Any = None
    success: bool | None = None
    frames: dict | None = None  # the camera frames it was fused from ({name: Frame}), in-process only


@dataclass
class Decision:
    """A decider's keyframe: position (3,) m, quaternion (4,) x y z w in panda_link0 (the tool frame
    panda_grasptarget), gripper_open after the move, ignore_collisions; extra: JSON-able notes."""

    position: np.ndarray
    quaternion: np.ndarray
    gripper_open: bool
    ignore_collisions: bool
    extra: dict = field(default_factory=dict)


class DeciderDone(Exception):
    """Raised by a decider that has nothing more to do (an expert past its last keyframe)."""


class Decider(Protocol):
    source: str  # "policy" | "expert" | ...

    def reset(self, command: str) -> None: ...

    def decide(self, obs: Observation, command: str, proprio: np.ndarray, step: int) -> Decision: ...


@dataclass
class StepRecord:
    """One step: the observation stamp (s), the /rvt/action dict, the executor's final status dict
    (None if it never finished), decision latency (wall s: proprio + decide + message), success after it.
    observe_s: wall s to make the observation (in-process: render the cameras + fuse), None if unknown;
    observe_s + decision_latency_s is the in-process "settled -> action" time."""

    step: int
    observation_stamp: float
    action: dict
    result: dict | None = None
    decision_latency_s: float = 0.0
    success: bool | None = None
    observe_s: float | None = None

    def to_dict(self) -> dict:
        return asdict(self)


@dataclass
class EpisodeResult:
    """outcome: succeeded | failed | stopped; reason says why it ended ("max_steps" when it ran out)."""

    outcome: str
    reason: str
    steps: list[StepRecord]
    command: str
    source: str

    @property
    def success(self) -> bool:
        return self.outcome == "succeeded"

    def to_dict(self) -> dict:
        return {"outcome": self.outcome, "reason": self.reason, "success": self.success, "command": self.command,
                "source": self.source, "steps": [s.to_dict() for s in self.steps]}


class EpisodeLoop:
    """The episode state machine (see the module docstring). Not thread-safe: callers serialize.

    decider: a Decider; command: the language goal; acted_on: the words the decider gets in its
    place (default: the command; policy_node's nearest trained command, rvt_ros.policy.grounding);
    max_steps: keyframes at most (the agent's max_steps for a policy); start_s: the clock at the
    start (observations must come after it);
    stop_on_success: end as soon as success is reported (else run to max_steps / the decider's end).
    """

    def __init__(self, decider: Decider, command: str, max_steps: int = MAX_STEPS, start_s: float = 0.0,
                 proprio: ProprioSpec | None = None, id_prefix: str | None = None, acted_on: str | None = None):
        if max_steps < 1:
            raise ValueError(f"max_steps must be >= 1, got {max_steps}")
        self.decider = decider
        self.command = command
        self.acted_on = acted_on or command
        self.max_steps = int(max_steps)
        self.proprio = proprio or getattr(decider, "proprio", None) or ProprioSpec(max_steps=max(2, self.max_steps))
        self.id_prefix = id_prefix or uuid.uuid4().hex[:8]
        self.step = 0  # keyframes executed
        self.gripper_open = True  # the last commanded state; the Panda starts open
        self.observation_after = float(start_s)
        self.state = "waiting_for_views"
        self.reason = ""
        self.outcome: str | None = None
        self.records: list[StepRecord] = []
        self.pending: StepRecord | None = None
        self.transitions: list[tuple[str, str, float]] = [("waiting_for_views", "", float(start_s))]
        decider.reset(self.acted_on)

    # ---- queries -------------------------------------------------------------------------------
    @property
    def running(self) -> bool:
        return self.state in RUNNING_STATES

    def accepts(self, stamp_s: float) -> bool:
        """True when an observation stamped stamp_s may be decided on now."""
        return self.state == "waiting_for_views" and stamp_s > self.observation_after

    def result(self) -> EpisodeResult:
        return EpisodeResult(self.outcome or self.state, self.reason, list(self.records), self.command, self.decider.source)

    # ---- transitions ---------------------------------------------------------------------------
    def _go(self, state: str, now_s: float, reason: str = "") -> None:
        self.state, self.reason = state, reason
        if state in FINAL_STATES:
            self.outcome = state
        self.transitions.append((state, reason, float(now_s)))

    def decide(self, obs: Observation, now_s: float, wall: Callable[[], float] = time.perf_counter) -> dict | None:
        """Decide on `obs` (which must be accepted). Returns the /rvt/action dict to send (schema
        keyframe_action), or None when the loop finished instead (decider done or failed)."""
        if not self.accepts(obs.stamp):
            raise RuntimeError(f"observation at {obs.stamp} not accepted in state {self.state} (after {self.observation_after})")
        t0 = wall()
        self._go("deciding", now_s)
        try:
            proprio = self.proprio.build(self.gripper_open, obs.fingers_m, self.step)
            d = self.decider.decide(obs, self.acted_on, proprio, self.step)
        except DeciderDone as e:
            self._go("failed", now_s, f"{e}, and the task did not succeed")
            return None
        except Exception as e:  # noqa: BLE001 - a bad observation or model error ends the episode, never the node
            self._go("failed", now_s, f"decision failed: {type(e).__name__}: {e}")
            return None
        action = {
            "id": f"{self.id_prefix}-{self.step}",
            "stamp": float(now_s),
            "observation_stamp": float(obs.stamp),
            "step": int(self.step),
            "command": self.command,
            "position": [float(v) for v in d.position],
            "quaternion": [float(v) for v in d.quaternion],
            "gripper_open": bool(d.gripper_open),
            "ignore_collisions": bool(d.ignore_collisions),
            "source": self.decider.source,
            **d.extra,
        }
        self.pending = StepRecord(self.step, float(obs.stamp), action, decision_latency_s=wall() - t0)
        self.records.append(self.pending)
        self._go("executing", now_s)
        return action

    def executed(self, result: dict, now_s: float, success: bool | None = None) -> None:
        """The executor's final status (dict, schema executor_status) for the pending action.
        success: the task's success right after it, when known."""
        if self.pending is None or self.state != "executing":
            return
        rec, self.pending = self.pending, None
        rec.result, rec.success = result, success
        state = result.get("state")
        if state != "succeeded":
            self._go("failed", now_s, f"executor {state}: {result.get('reason', '')}".rstrip(": "))
            return
        self.step += 1
        self.gripper_open = bool(rec.action["gripper_open"])
        settled = result.get("settled_stamp")
        self.observation_after = float(settled if settled is not None else now_s)
        if success:
            self._go("succeeded", now_s, "task succeeded")
        elif self.step >= self.max_steps:
            self._go("failed", now_s, f"max_steps: {self.max_steps} keyframes without success")
        else:
            self._go("waiting_for_views", now_s)

    def succeeded(self, now_s: float, reason: str = "task succeeded") -> None:
        if self.running:
            if self.pending is not None:
                self.pending.success = True
            self._go("succeeded", now_s, reason)

    def stop(self, reason: str, now_s: float) -> None:
        if self.running:
            self._go("stopped", now_s, reason)

    def fail(self, reason: str, now_s: float) -> None:
        if self.running:
            self._go("failed", now_s, reason)


def failure_kind(reason: str) -> str:
    """A short category of an episode's end reason (numbers blanked, whitespace squeezed, at most
    90 characters), for counting failures by kind."""
    text = re.sub(r"[-+]?\d+(\.\d+)?(e[-+]?\d+)?", "#", reason)
    text = re.sub(r"\s+", " ", text).strip()
    return text[:90] or "unknown"


class Environment(Protocol):
    """What EpisodeRunner drives (rvt_ros.episode.sim_env.SimEnv is one)."""

    @property
    def time_s(self) -> float: ...

    def description(self) -> str: ...

    def observe(self, after_s: float) -> Observation: ...

    def execute(self, action: dict) -> dict: ...

    def success(self) -> bool: ...


class EpisodeRunner:
    """Runs one episode in one process: observe, decide, execute, repeat, with EpisodeLoop.

    env: an Environment (SimEnv); decider: AgentDecider | ExpertDecider | any Decider.
    max_steps: default the decider's max_steps (the checkpoint's for an agent), else 25.
    should_stop(): polled before each step; True ends the episode as "stopped".
    on_step(record): called after each executed step (progress bars, bag writers).
    """

    def __init__(self, env: Environment, decider: Decider, max_steps: int | None = None,
                 should_stop: Callable[[], bool] | None = None, on_step: Callable[[StepRecord], None] | None = None):
        self.env = env
        self.decider = decider
        self.max_steps = int(max_steps or getattr(decider, "max_steps", None) or MAX_STEPS)
        self.should_stop = should_stop or (lambda: False)
        self.on_step = on_step
        self.loop: EpisodeLoop | None = None

    def run(self, command: str | None = None, acted_on: str | None = None) -> EpisodeResult:
        """command: the language goal (default: the scene's canonical description); acted_on: the
        words the decider gets in its place (EpisodeLoop)."""
        env = self.env
        command = command or env.description()
        self.loop = loop = EpisodeLoop(self.decider, command, self.max_steps, start_s=env.time_s - 1e-9, acted_on=acted_on)
        while loop.running:
            if self.should_stop():
                loop.stop("stop requested", env.time_s)
                break
            t0 = time.perf_counter()
            obs = env.observe(loop.observation_after)
            observe_s = time.perf_counter() - t0
            action = loop.decide(obs, env.time_s)
            if action is None:
                break
            loop.records[-1].observe_s = observe_s
            result = env.execute(action)
            loop.executed(result, env.time_s, env.success())
            if self.on_step is not None:
                self.on_step(loop.records[-1])
        return loop.result()


__all__ = [
    "Decider", "DeciderDone", "Decision", "EpisodeLoop", "EpisodeResult", "EpisodeRunner", "Environment",
    "Observation", "StepRecord", "FINAL_STATES", "RUNNING_STATES", "failure_kind",
]
