"""The ROS-free Executor state machine, closed around the sim's own trajectory controllers (a robot
that tracks its set point perfectly): transitions, done detection, invalid actions, stop, dry run,
partial joint states."""
from __future__ import annotations

import json

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from rvt_ros.control.executor import ArmGoal, Executor, ExecutorConfig, HandGoal, PathMarker, Status
from rvt_ros.control.safety import SafetyConfig
from rvt_ros.core import franka, schemas
from rvt_ros.sim.controller import ARM, HAND, JointTrajectoryController

DOWN = Rotation.from_euler("xyz", [180, 0, 0], degrees=True).as_quat().tolist()


class Loop:
    """Executor + two set-point controllers; the 'measured' state is the set point (sim time)."""

    def __init__(self, ex: Executor, finger_stop_m: float | None = None):
        self.ex = ex
        self.arm = JointTrajectoryController(ARM, franka.Q_READY)
        self.hand = JointTrajectoryController(HAND, np.full(2, franka.FINGER_MAX_M))
        self.t = 0.0
        self.finger_stop_m = finger_stop_m  # an object between the fingers stops them here
        self.outs: list = []
        self.trace: list = []  # (t, the arm set point's velocity (7,)) at every feed
        self.feed()

    def feed(self):
        q, dq = self.arm.sample(self.t)
        self.trace.append((self.t, dq))
        f, df = self.hand.sample(self.t)
        if self.finger_stop_m is not None and f[0] <= self.finger_stop_m:
            f, df = np.full(2, self.finger_stop_m), np.zeros(2)  # the object keeps them apart
        self.ex.joint_state(list(franka.ARM_JOINTS), q, dq)
        self.ex.joint_state(list(franka.FINGER_JOINTS), f, df)  # a separate, partial message

    def handle(self, outs):
        self.outs += outs
        for o in outs:
            if isinstance(o, ArmGoal):
                self.arm.submit(o.joint_names, o.times_s, o.positions, o.velocities, now_s=self.t)
            elif isinstance(o, HandGoal):
                self.hand.submit(o.joint_names, o.times_s, o.positions, now_s=self.t)

    def act(self, **fields):
        msg = {"id": "a1", "stamp": self.t, "position": [0.5, 0.1, 0.2], "quaternion": DOWN,
               "gripper_open": True, "ignore_collisions": True, "source": "test"}
        msg.update(fields)
        self.handle(self.ex.action(json.dumps(msg), self.t))  # sim time waits for the planner, as in process

    def run(self, until_s: float, dt: float = 0.01):
        end = self.t + until_s
        while self.t < end and self.ex.active is not None:
            self.t += dt
            self.feed()
            self.handle(self.ex.tick(self.t))

    def statuses(self):
        return [o.message for o in self.outs if isinstance(o, Status)]


@pytest.fixture(scope="module")
def executor():
    return Executor(ExecutorConfig())


def test_valid_action_runs_to_success(executor):
    loop = Loop(executor)
    loop.act(id="go", position=[0.5, 0.15, 0.15])
    loop.run(20.0)
    states = [s["state"] for s in loop.statuses()]
    assert states == ["planning", "executing", "succeeded"]
    final = loop.statuses()[-1]
    schemas.validate("executor_status", final)
    assert final["id"] == "go" and final["remaining_error"]["position_m"] < 0.005
    assert final["remaining_error"]["rotation_deg"] < 3.0
    assert final["settled_stamp"] >= final["timings"]["execution_s"]
    assert any(isinstance(o, PathMarker) for o in loop.outs)
    assert final["gripper_open"] is True and final["grasped"] is False and final["reached"] is True


def test_a_trajectory_the_controller_ignores_fails(executor):
    loop = Loop(executor)
    loop.handle = lambda outs: loop.outs.extend(outs)  # a controller that drops every goal
    loop.act(id="lost", position=[0.5, 0.15, 0.15])
    loop.run(20.0)
    final = loop.statuses()[-1]
    assert final["state"] == "failed" and "did not move" in final["reason"]


@pytest.mark.parametrize(
    "text, reason",
    [
        ("{not json", "malformed action"),
        (json.dumps({"id": "x", "stamp": 0}), "malformed action"),
        ('{"id": "n", "stamp": 0, "position": [NaN, 0, 0.2], "quaternion": [1, 0, 0, 0], "gripper_open": true, "ignore_collisions": true}', "NaN"),
        (json.dumps({"id": "o", "stamp": 0, "position": [1.5, 0, 0.2], "quaternion": DOWN, "gripper_open": True, "ignore_collisions": True}), "outside the workspace"),
        (json.dumps({"id": "u", "stamp": 0, "position": [0.3, 0, 0.0], "quaternion": [0, 0, 0, 1], "gripper_open": True, "ignore_collisions": True}), "unreachable"),
        (json.dumps({"id": "j", "stamp": 0, "position": [0.8, 0.3, 0.05], "quaternion": DOWN, "gripper_open": True, "ignore_collisions": True}), "translation jump"),
    ],
)
def test_invalid_actions_fail_with_reason_and_no_motion(executor, text, reason):
    loop = Loop(executor)
    loop.handle(executor.action(text, 0.0))
    assert not any(isinstance(o, (ArmGoal, HandGoal)) for o in loop.outs)
    final = loop.statuses()[-1]
    assert final["state"] == "failed" and reason in final["reason"], final
    assert executor.active is None


def test_close_on_an_object_reports_grasped(executor):
    loop = Loop(executor, finger_stop_m=0.025)
    loop.act(id="close", position=[0.45, 0.0, 0.2], gripper_open=False)
    loop.run(20.0)
    final = loop.statuses()[-1]
    assert final["state"] == "succeeded" and final["grasped"] is True and final["gripper_open"] is False
    hand = [o for o in loop.outs if isinstance(o, HandGoal)]
    assert len(hand) == 1 and np.allclose(hand[0].positions, 0.0)
    # Opening again: the hand controller's set point is at "closed" (the block stopped the
    # fingers, not the controller), so the goal must be timed from there or it is rejected.
    loop.act(id="open", position=[0.45, 0.0, 0.25], gripper_open=True)
    loop.run(20.0)
    assert loop.statuses()[-1]["state"] == "succeeded" and loop.ex.fingers()[0][0] == pytest.approx(0.04, abs=1e-3)


def test_stop_halts_with_a_stop_trajectory(executor):
    loop = Loop(executor)
    loop.act(id="long", position=[0.6, -0.25, 0.1])
    loop.run(0.4)  # mid-motion
    assert executor.active is not None
    q_before, dq_before = loop.arm.sample(loop.t)
    assert np.max(np.abs(dq_before)) > 0.05
    loop.handle(executor.stop(loop.t))
    assert loop.statuses()[-1]["state"] == "stopped"
    stop = [o for o in loop.outs if isinstance(o, ArmGoal)][-1]
    assert stop.times_s[-1] < 1.0 and np.allclose(stop.velocities[-1], 0.0, atol=1e-6)
    # after the stop trajectory the set point holds
    q_end, dq_end = loop.arm.sample(loop.t + 2.0)
    assert np.allclose(dq_end, 0.0) and np.allclose(loop.arm.sample(loop.t + 3.0)[0], q_end)
    assert np.max(np.abs(q_end - q_before)) < 0.3


def test_dry_run_plans_without_motion():
    ex = Executor(ExecutorConfig(dry_run=True))
    loop = Loop(ex)
    loop.act(id="dry", position=[0.5, 0.15, 0.15])
    assert not any(isinstance(o, (ArmGoal, HandGoal)) for o in loop.outs)
    assert any(isinstance(o, PathMarker) for o in loop.outs)
    final = loop.statuses()[-1]
    assert final["state"] == "succeeded" and "dry run" in final["reason"] and final["dry_run"] is True


def test_partial_joint_states_are_merged_by_name():
    ex = Executor(ExecutorConfig(safety=SafetyConfig()))
    assert not ex.has_state
    ex.joint_state(list(franka.ARM_JOINTS[:4]), franka.Q_READY[:4], [])
    assert not ex.has_state
    ex.joint_state(["panda_finger_joint1", *franka.ARM_JOINTS[4:]][::-1], [*franka.Q_READY[4:][::-1], 0.01], [])
    assert ex.has_state and np.allclose(ex.q(), franka.Q_READY)
    assert ex.fingers()[0][0] == pytest.approx(0.01)


def test_stale_joint_states_are_refused():
    ex = Executor(ExecutorConfig())
    ex.joint_state(list(franka.ARM_JOINTS), franka.Q_READY, [], stamp_s=10.0)
    msg = {"id": "s", "stamp": 0, "position": [0.5, 0.1, 0.2], "quaternion": DOWN, "gripper_open": True, "ignore_collisions": True}
    outs = ex.action(json.dumps(msg), 12.0)
    assert outs[-1].message["state"] == "failed" and "stale" in outs[-1].message["reason"]
    assert not any(isinstance(o, ArmGoal) for o in outs)


#: Slack on the acceleration limits when a replacing trajectory's brake is checked through the
#: sampled set point: finite differences over 10 ms steps of a jerk-limited profile.
ACCEL_SLACK = 1.05


def test_an_action_while_moving_replaces_the_running_one_without_a_jump_in_velocity(executor):
    loop = Loop(executor)
    loop.act(id="first", position=[0.5, 0.15, 0.15])
    loop.run(0.4)
    assert loop.ex.active.id == "first" and np.abs(loop.arm.sample(loop.t)[1]).max() > 0.05  # moving
    loop.act(id="second", position=[0.4, -0.1, 0.3])
    first = [s for s in loop.statuses() if s["id"] == "first"]
    assert first[-1]["state"] == "stopped" and first[-1]["reason"] == "preempted by action 'second'"
    loop.run(20.0)
    final = loop.statuses()[-1]
    assert final["id"] == "second" and final["state"] == "succeeded" and final["reached"], final
    times = np.array([t for t, _ in loop.trace])
    velocities = np.array([dq for _, dq in loop.trace])
    accel = np.abs(np.diff(velocities, axis=0)) / np.diff(times)[:, None]
    assert (accel <= franka.DDQ_MAX * ACCEL_SLACK).all(), (accel / franka.DDQ_MAX).max()


def test_a_refused_action_leaves_the_running_one_alone(executor):
    loop = Loop(executor)
    loop.act(id="first", position=[0.5, 0.15, 0.15])
    loop.run(0.3)
    loop.handle(executor.action("{not json", loop.t))
    loop.act(id="far", position=[1.5, 0.0, 0.2])  # outside the workspace
    refused = [s for s in loop.statuses() if s["id"] in ("", "far")]
    assert [s["state"] for s in refused] == ["failed", "failed"]
    assert loop.statuses()[-1]["id"] == "first" and loop.statuses()[-1]["state"] == "executing"
    assert sum(isinstance(o, ArmGoal) for o in loop.outs) == 1
    loop.run(20.0)
    assert loop.statuses()[-1]["id"] == "first" and loop.statuses()[-1]["state"] == "succeeded"


def test_next_goal_is_accepted_when_contact_held_the_arm_off_its_set_point():
    ex = Executor(ExecutorConfig())
    loop = Loop(ex)
    loop.act(id="press", position=[0.5, 0.1, 0.2])
    loop.run(20.0)
    assert loop.statuses()[-1]["state"] == "succeeded"
    # contact: the arm rests 0.06 rad short of where its controller holds it
    held = loop.arm.sample(loop.t)[0] - np.array([0.06, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0])
    ex.joint_state(list(franka.ARM_JOINTS), held, np.zeros(7))
    outs = ex.action(json.dumps({"id": "next", "stamp": 0, "position": [0.45, -0.1, 0.25], "quaternion": DOWN,
                                 "gripper_open": True, "ignore_collisions": True}), loop.t)
    goal = next(o for o in outs if isinstance(o, ArmGoal))
    loop.arm.submit(goal.joint_names, goal.times_s, goal.positions, goal.velocities, now_s=loop.t)  # raises if too fast
    assert outs[-1].message["timings"]["lead_in_s"] > 0.0


class DisturbedLoop(Loop):
    """Loop whose measured arm state, once its goal trajectory has ended, is the set point changed
    by disturb(seconds past the end, q, dq) -> (q, dq): contact the set-point model lacks."""

    def __init__(self, ex: Executor, disturb):
        self.disturb, self.end_s = disturb, None
        super().__init__(ex)

    def feed(self):
        super().feed()
        a = self.ex.active
        if a is not None and a.plan is not None and a.phase == "arm":
            self.end_s = a.start_s + a.plan.trajectory.duration_s
        past = None if self.end_s is None else self.t - self.end_s
        if past is not None and past > 0:
            q, dq = self.disturb(past, *self.arm.sample(self.t))
            self.ex.joint_state(list(franka.ARM_JOINTS), q, dq)


def _jammed(past, q, dq):
    # a peg jammed in its hole: joint 6 held 0.15 rad short, chattering with 0.3 rad/s spikes
    # more often than the still hold (as seen in insert_peg episodes)
    q, dq = q.copy(), dq.copy()
    spike = int(round(past / 0.01)) % 10 == 0
    q[5] -= 0.15 + (0.003 if spike else 0.0)
    dq[5] = 0.3 if spike else 0.0
    return q, dq


def _drifting(past, q, dq):
    # an arm still on its way: joint 6 creeps at 0.05 rad/s and never stops
    q, dq = q.copy(), dq.copy()
    q[5] -= 0.05 * past
    dq[5] = -0.05
    return q, dq


def test_an_arm_jammed_in_contact_counts_as_settled_there():
    loop = DisturbedLoop(Executor(ExecutorConfig()), _jammed)
    loop.act(id="jam", position=[0.5, 0.15, 0.15], gripper_open=False)
    loop.run(30.0)
    final = loop.statuses()[-1]
    assert final["state"] == "succeeded" and final["reached"] is False, final
    assert final["remaining_error"]["rotation_deg"] > 3.0
    assert final["stamp"] > loop.ex.config.settle_timeout_s  # it waited for the timeout first
    assert any(isinstance(o, HandGoal) for o in loop.outs)  # the gripper step still ran


def test_an_arm_still_moving_after_the_settle_timeout_fails():
    loop = DisturbedLoop(Executor(ExecutorConfig()), _drifting)
    loop.act(id="drift", position=[0.5, 0.15, 0.15], gripper_open=False)
    loop.run(30.0)
    final = loop.statuses()[-1]
    assert final["state"] == "failed" and "did not settle" in final["reason"], final
    assert not any(isinstance(o, HandGoal) for o in loop.outs)


def test_a_stop_while_a_replacing_trajectory_still_brakes_stays_smooth(executor):
    loop = Loop(executor)
    loop.act(id="first", position=[0.5, 0.15, 0.15])
    loop.run(0.4)
    loop.act(id="second", position=[0.4, -0.1, 0.3])
    loop.run(0.15)  # inside the brake that precedes the second plan
    loop.handle(executor.stop(loop.t))
    assert loop.statuses()[-1]["id"] == "second" and loop.statuses()[-1]["state"] == "stopped"
    for _ in range(200):
        loop.t += 0.01
        loop.feed()
    times = np.array([t for t, _ in loop.trace])
    velocities = np.array([dq for _, dq in loop.trace])
    accel = np.abs(np.diff(velocities, axis=0)) / np.diff(times)[:, None]
    assert (accel <= franka.DDQ_MAX * ACCEL_SLACK).all(), (accel / franka.DDQ_MAX).max()
    assert np.abs(velocities[-1]).max() < 1e-6  # at rest, held
