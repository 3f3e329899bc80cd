"""The task suite beyond stack_blocks: registry, pure layouts inside the workspace, success
predicates that start false, expert keyframes within the design's rules, and every expert run
through the real executor logic (control.Executor) and physics (sim.World)."""
from __future__ import annotations

import numpy as np
import pybullet as pb
import pytest

from rvt_ros.core.limits import MAX_STEPS
from rvt_ros.core.workspace import Workspace
from rvt_ros.learning.experts import run_episode
from rvt_ros.policy.rotation import canonicalize_yaw, geodesic_deg, quat_to_euler_deg
from rvt_ros.sim import tasks

NEW_TASKS = [n for n in tasks.task_names() if n != "stack_blocks"]


@pytest.fixture
def client():
    c = pb.connect(pb.DIRECT)
    yield c
    pb.disconnect(c)


def test_suite_size_and_language():
    names = tasks.task_names()
    assert len(names) >= 8
    assert sum(tasks.get_task(n).num_variations() for n in names) >= 60
    for n in NEW_TASKS:
        t = tasks.get_task(n)
        assert t.num_variations() >= 3, f"{n}: several meaningful variations"
        goals = [t.descriptions(v) for v in range(t.num_variations())]
        assert len({g[0] for g in goals}) == len(goals), f"{n}: every variation has its own goal"
        assert all(len(set(g)) >= 3 for g in goals), f"{n}: several phrasings"


@pytest.mark.parametrize("name", NEW_TASKS)
def test_layout_is_pure_varied_in_reach_and_not_yet_solved(name, client):
    t = tasks.get_task(name)
    ws = Workspace.sim_table()
    a = tasks.build_task(client, name, 1 % t.num_variations(), 7)
    sa = tasks.read_state(client, a)
    other = pb.connect(pb.DIRECT)
    try:
        b = tasks.build_task(other, name, 1 % t.num_variations(), 7)
        sb = tasks.read_state(other, b)
        c = tasks.build_task(other, name, 1 % t.num_variations(), 8)
        sc = tasks.read_state(other, c)
    finally:
        pb.disconnect(other)
    assert a.info == b.info and [x.name for x in a.bodies] == [x.name for x in b.bodies]
    for n in sa.poses:
        assert np.array_equal(sa.poses[n][0], sb.poses[n][0]), "same (task, variation, seed), same scene"
        assert ws.contains(np.asarray(sa.poses[n][0])[None], 0.0)[0], f"{n} outside the workspace cube"
    assert max(np.abs(sa.poses[n][0] - sc.poses[n][0]).max() for n in sa.poses) > 0.01, "another seed, another layout"
    assert sa.joints == sb.joints
    for v in range(t.num_variations()):
        s = tasks.build_task(client, name, v, 3)
        assert not t.success(s, tasks.read_state(client, s)), f"variation {v} is solved before anyone acts"


@pytest.mark.parametrize("name", NEW_TASKS)
def test_expert_keyframes_follow_the_rules(name, client):
    t = tasks.get_task(name)
    for v in range(t.num_variations()):
        s = tasks.build_task(client, name, v, v)
        kfs = t.expert(s, tasks.read_state(client, s))
        assert 1 <= len(kfs) <= MAX_STEPS
        for kf in kfs:
            assert np.isclose(np.linalg.norm(kf.quaternion), 1.0)
            euler = quat_to_euler_deg(kf.quaternion)
            assert abs(euler[1]) <= 60 + 1e-6, f"{name} {kf.name}: pitch {euler[1]:.1f} deg"
            assert geodesic_deg(canonicalize_yaw(kf.quaternion), kf.quaternion) < 1e-3, f"{name} {kf.name}: yaw not canonical"
            assert Workspace.sim_table().contains(np.asarray(kf.position)[None], 0.0)[0], f"{kf.name} outside the workspace"


@pytest.mark.parametrize("name", NEW_TASKS)
def test_expert_solves_the_task_through_the_executor(name):
    t = tasks.get_task(name)
    for seed in (0, 1):
        r = run_episode(name, seed % t.num_variations(), seed)
        assert r.failed_actions == 0, r.failures
        assert r.success, f"{name} seed {seed}: the expert did not solve it"


@pytest.mark.slow
@pytest.mark.parametrize("name", [pytest.param(n, marks=pytest.mark.ci) if n == "open_drawer" else n for n in NEW_TASKS])
def test_expert_success_rate_over_seeds(name):
    """The bigger sweep: 10 more seeds per task, >= 9 solved (the full 50-seed table comes from
    `rvt-ros bench experts`)."""
    t = tasks.get_task(name)
    ok = sum(run_episode(name, s % t.num_variations(), s).success for s in range(2, 12))
    assert ok >= 9, f"{name}: {ok}/10"


def test_articulated_props_publish_their_joints():
    """Drawers, buttons and taps are joints of their props: the World's snapshot (/sim/object_joints)
    carries them, they start at 0, and a render mirror takes their positions from a snapshot."""
    from rvt_ros.sim.world import World, build_scene

    expected = {
        "open_drawer": {"cabinet/drawer_left", "cabinet/drawer_middle", "cabinet/drawer_right"},
        "push_buttons": {"button0/plunger", "button1/plunger", "button2/plunger"},
        "turn_tap": {"tap/left", "tap/right"},
    }
    for name, joints in expected.items():
        w = World(name, 0, 5)
        mirror_client = pb.connect(pb.DIRECT)
        try:
            w.step(24)
            snap = w.snapshot()
            assert set(snap.object_joint_names) == joints
            assert np.allclose(snap.object_joint_position, 0.0, atol=1e-3), "every joint starts closed / at rest"
            b = w.scene.task.bodies[0]
            pb.resetJointState(b.body_id, b.joint_indices[0], 0.05, 0.0, physicsClientId=w.client)
            mirror = build_scene(mirror_client, name, 0, 5, physics=False)
            mirror.apply(w.snapshot())
            assert mirror.object_state().joints[b.joints[0]] == pytest.approx(0.05)
        finally:
            pb.disconnect(mirror_client)
            w.close()


def test_a_kicked_prop_joint_comes_to_rest():
    """A knock (a released grasp, a finger brushing past) must not leave a prop moving: pybullet
    applies joint damping explicitly, so a damping too large for a light link's inertia feeds the
    motion instead of damping it (a tap lever once spun at 64 rad/s for the rest of an episode)."""
    from rvt_ros.sim.world import PHYSICS_HZ, World

    for name in ("open_drawer", "push_buttons", "turn_tap"):
        w = World(name, 0, 5)
        try:
            w.step(24)
            for b in w.scene.task.bodies:
                for joint, j in zip(b.joints, b.joint_indices):
                    prismatic = pb.getJointInfo(b.body_id, j, physicsClientId=w.client)[2] == pb.JOINT_PRISMATIC
                    q0 = pb.getJointState(b.body_id, j, physicsClientId=w.client)[0]
                    pb.resetJointState(b.body_id, j, q0, 0.3 if prismatic else 3.0, physicsClientId=w.client)
                    w.step(PHYSICS_HZ)  # 1 s
                    q, v = pb.getJointState(b.body_id, j, physicsClientId=w.client)[:2]
                    assert abs(v) < 1e-3, f"{name} {joint}: still moving at {v:.3f} after 1 s"
                    assert abs(q - q0) < (0.3 if prismatic else 3.0), f"{name} {joint}: ran from {q0:.3f} to {q:.3f}"
        finally:
            w.close()


def test_push_buttons_success_needs_the_commanded_order():
    from rvt_ros.sim.tasks.push_buttons import SEQUENCES, TRAVEL_M
    from rvt_ros.sim.world import World

    variation = next(v for v, seq in enumerate(SEQUENCES) if len(seq) == 2)
    w = World("push_buttons", variation, 3)
    try:
        def press(names):
            for name in names:
                b = w.scene.task.body(name)
                pb.resetJointState(b.body_id, b.joint_indices[0], TRAVEL_M, 0.0, physicsClientId=w.client)
                w.step(2)  # the latching friction holds it in

        targets = w.scene.task.info["targets"]
        press(targets[::-1])
        assert w.scene.task.info["pressed_order"] == targets[::-1]
        assert not w.scene.success(), "both buttons are in, in the wrong order"
        w.reset("push_buttons", variation, 3)
        assert w.scene.task.info["pressed_order"] == []
        press(targets)
        assert w.scene.success()
        assert w.episode()["info"]["pressed_order"] == targets
    finally:
        w.close()


def test_slide_perturbed_expert_turns_only_its_run_up_about_the_block(client):
    from rvt_ros.sim.tasks.slide_block_to_target import RUN_UP_ERROR_DEG

    t = tasks.get_task("slide_block_to_target")
    scene = tasks.build_task(client, t.name, 0, 3)
    state = tasks.read_state(client, scene)
    clean = t.expert(scene, state)
    b = np.asarray(state.poses["block"][0])[:2]
    turns = []
    for seed in range(20):
        plan = t.perturbed_expert(scene, state, np.random.default_rng(seed))
        assert [k.perturbed for k in plan] == [False, True, True] + [False] * (len(clean) - 3)
        for k, c in zip(plan[:1] + plan[3:], clean[:1] + clean[3:]):  # the stop, the push and the retreat are the expert's
            np.testing.assert_array_equal(k.position, c.position)
        for k, c in zip(plan[1:3], clean[1:3]):  # same height, same distance from the block, turned
            assert k.position[2] == c.position[2]
            assert np.linalg.norm(k.position[:2] - b) == pytest.approx(np.linalg.norm(c.position[:2] - b))
        u, v = plan[1].position[:2] - b, clean[1].position[:2] - b
        turns.append(np.rad2deg(np.arctan2(v[0] * u[1] - v[1] * u[0], v @ u)))
    assert all(RUN_UP_ERROR_DEG[0] - 1e-6 <= abs(a) <= RUN_UP_ERROR_DEG[1] + 1e-6 for a in turns)
    assert min(turns) < 0 < max(turns)  # either way
    with pytest.raises(NotImplementedError, match="no perturbed expert"):
        tasks.get_task("stack_blocks").perturbed_expert(scene, state, np.random.default_rng(0))
