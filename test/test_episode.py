"""EpisodeRunner / EpisodeLoop in one process over SimEnv: real pybullet, real executor, real fusion."""
from __future__ import annotations

import numpy as np
import pytest

from rvt_ros.core import schemas
from rvt_ros.episode.deciders import ExpertDecider
from rvt_ros.episode.loop import Decision, EpisodeLoop, EpisodeRunner, Observation
from rvt_ros.episode.sim_env import SimEnv, SimEnvConfig, SimEnvHooks

SMALL = SimEnvConfig(cameras=("front", "wrist"), width=64, height=64)


@pytest.fixture
def env():
    e = SimEnv("stack_blocks", 0, 0, SMALL)
    yield e
    e.close()


@pytest.mark.parametrize("seed", [1, 2, 5])
def test_stack_blocks_expert_succeeds(seed):
    statuses = []
    env = SimEnv("stack_blocks", 0, seed, SMALL, hooks=SimEnvHooks(status=statuses.append))
    try:
        result = EpisodeRunner(env, ExpertDecider()).run()
        assert result.success, (result.reason, [s.result for s in result.steps])
        assert env.success()
        assert result.command == env.description()
        # every step: a schema-valid action, decided from an observation after the previous settling
        settled = -1.0
        for k, rec in enumerate(result.steps):
            schemas.validate("keyframe_action", rec.action)
            assert rec.action["step"] == k and rec.action["source"] == "expert"
            assert rec.observation_stamp > settled
            assert rec.result["state"] == "succeeded"
            settled = rec.result["settled_stamp"]
            assert rec.decision_latency_s >= 0
        assert result.steps[-1].success is True
        assert all(s["state"] != "failed" for s in statuses)
    finally:
        env.close()


def test_max_steps_ends_the_episode(env):
    result = EpisodeRunner(env, ExpertDecider(), max_steps=3).run()
    assert result.outcome == "failed" and result.reason.startswith("max_steps")
    assert len(result.steps) == 3
    assert not env.success()


def test_stop_request_ends_the_episode(env):
    done = []
    runner = EpisodeRunner(env, ExpertDecider(), should_stop=lambda: len(done) >= 2, on_step=done.append)
    result = runner.run()
    assert result.outcome == "stopped" and result.reason == "stop requested"
    assert len(result.steps) == 2 and len(done) == 2


class _Fixed:
    """A decider that always asks for one pose."""

    source = "test"
    max_steps = 25

    def __init__(self, position):
        self.position = np.asarray(position, float)

    def reset(self, command):
        pass

    def decide(self, obs, command, proprio, step):
        self.proprio = proprio
        return Decision(self.position, np.array([1.0, 0.0, 0.0, 0.0]), True, True)


def test_executor_failure_ends_the_episode(env):
    # far outside the reachable workspace: the executor refuses it, the loop ends with its reason
    result = EpisodeRunner(env, _Fixed([3.0, 0.0, 0.5])).run("reach very far")
    assert result.outcome == "failed"
    assert result.reason.startswith("executor failed")
    assert len(result.steps) == 1 and result.steps[0].result["state"] == "failed"


def test_a_scene_plays_the_same_after_other_scenes(env):
    """eval and generate workers run scenes in any order: a scene's episode must not depend on it."""
    def two_keyframes(e):
        result = EpisodeRunner(e, ExpertDecider(), max_steps=2).run()
        return [s.action["position"] for s in result.steps], e.world.snapshot().joint_position

    fresh = SimEnv("stack_blocks", 0, 3, SMALL)
    try:
        expected_actions, expected_q = two_keyframes(fresh)
    finally:
        fresh.close()
    EpisodeRunner(env, ExpertDecider(), max_steps=3).run()  # another scene first
    env.reset("stack_blocks", 0, 3)
    actions, q = two_keyframes(env)
    assert actions == expected_actions
    assert np.array_equal(q, expected_q)


def test_loop_refuses_old_observations_and_builds_proprio():
    d = _Fixed([0.5, 0.0, 0.3])
    loop = EpisodeLoop(d, "do it", max_steps=4, start_s=1.0)
    old = Observation(stamp=1.0, fingers_m=np.array([0.04, 0.04]))
    assert not loop.accepts(old.stamp)
    with pytest.raises(RuntimeError):
        loop.decide(old, 1.0)
    a = loop.decide(Observation(stamp=1.1, fingers_m=np.array([0.04, 0.04])), 1.2)
    assert loop.state == "executing" and a["observation_stamp"] == 1.1 and a["step"] == 0
    np.testing.assert_allclose(d.proprio, [1.0, 0.04, 0.04, 1.0])
    loop.executed({"id": a["id"], "state": "succeeded", "reason": "", "stamp": 2.0, "settled_stamp": 2.0}, 2.0, False)
    assert loop.state == "waiting_for_views" and loop.observation_after == 2.0 and loop.step == 1
    assert not loop.accepts(2.0) and loop.accepts(2.01)
    loop.decide(Observation(stamp=2.1, fingers_m=np.array([0.01, 0.01])), 2.1)
    np.testing.assert_allclose(d.proprio, [1.0, 0.01, 0.01, (1 - 1 / 3) * 2 - 1], rtol=1e-6)
    loop.succeeded(2.5)
    assert loop.outcome == "succeeded" and not loop.running
    loop.stop("late", 3.0)  # no effect once finished
    assert loop.outcome == "succeeded"
    assert [t[0] for t in loop.transitions] == [
        "waiting_for_views", "deciding", "executing", "waiting_for_views", "deciding", "executing", "succeeded"]


def test_untrained_agent_acts_in_process(env):
    from rvt_ros.episode.deciders import AgentDecider
    from rvt_ros.policy.agent import Agent

    agent = Agent.untrained("cpu")
    result = EpisodeRunner(env, AgentDecider(agent), max_steps=1).run()
    assert len(result.steps) == 1
    rec = result.steps[0]
    schemas.validate("keyframe_action", rec.action)
    assert rec.action["source"] == "policy" and "confidence" in rec.action
    assert result.outcome == "failed"  # one step and no success, or the executor refused the random pose
    assert bool(np.all(env.config.workspace.contains(np.asarray(rec.action["position"])[None], margin_m=1e-3)))
