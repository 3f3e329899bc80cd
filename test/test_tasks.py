"""The task registry and stack_blocks, without ROS."""
from __future__ import annotations

import numpy as np
import pybullet as pb
import pytest

from rvt_ros.sim import tasks
from rvt_ros.sim.tasks.stack_blocks import BLOCK_SIZE_M, PLATFORM_HEIGHT_M


@pytest.fixture
def client():
    c = pb.connect(pb.DIRECT)
    yield c
    pb.disconnect(c)


def test_registry():
    assert "stack_blocks" in tasks.task_names()
    t = tasks.get_task("stack_blocks")
    assert t.num_variations() == 60
    with pytest.raises(ValueError, match="unknown task"):
        tasks.get_task("no_such_task")
    with pytest.raises(ValueError, match="variation"):
        t.descriptions(60)
    with pytest.raises(ValueError, match="twice"):
        tasks.register(type(t))


def test_stack_blocks_variations_and_language():
    t = tasks.get_task("stack_blocks")
    assert t.descriptions(0)[0] == "stack 2 red blocks"
    assert t.descriptions(2)[0] == "stack 4 red blocks"
    assert t.descriptions(4)[0] == "stack 3 maroon blocks"
    firsts = {t.descriptions(v)[0] for v in range(t.num_variations())}
    assert len(firsts) == 60, "every variation has its own goal"


def test_build_is_a_pure_function_of_task_variation_seed(client):
    a = tasks.build_task(client, "stack_blocks", 5, 11)
    pa = tasks.read_state(client, a).poses
    other = pb.connect(pb.DIRECT)
    try:
        b = tasks.build_task(other, "stack_blocks", 5, 11)
        pb_ = tasks.read_state(other, b).poses
    finally:
        pb.disconnect(other)
    assert [x.name for x in a.bodies] == [x.name for x in b.bodies]
    assert a.info == b.info and a.descriptions == b.descriptions
    for name in pa:
        assert np.array_equal(pa[name][0], pb_[name][0]) and np.array_equal(pa[name][1], pb_[name][1])
    c = tasks.build_task(client, "stack_blocks", 5, 12)
    pc = tasks.read_state(client, c).poses
    assert max(np.abs(pa[n][0] - pc[n][0]).max() for n in pa) > 0.01, "another seed, another layout"


def test_scene_layout(client):
    s = tasks.build_task(client, "stack_blocks", 1, 3)
    state = tasks.read_state(client, s)
    kinds = [b.kind for b in s.bodies]
    assert kinds.count("platform") == 1 and kinds.count("block") == 6
    colors = [b.attrs["color"] for b in s.bodies if b.kind == "block"]
    assert colors[:4] == ["red"] * 4 and "red" not in colors[4:]
    xy = np.array([state.poses[b.name][0][:2] for b in s.bodies])
    radius = np.array([np.hypot(*b.attrs["size_m"][:2]) / 2 for b in s.bodies])
    gaps = np.linalg.norm(xy[:, None] - xy[None], axis=-1) - radius[:, None] - radius[None] + np.eye(len(xy))
    assert gaps.min() >= 0.03 - 1e-9, "props never overlap, and leave room for the fingers"
    for b in s.bodies:
        z = state.poses[b.name][0][2]
        assert z == pytest.approx(b.attrs["size_m"][2] / 2), "props stand on the table top (z = 0)"


def test_stack_blocks_success_predicate(client):
    s = tasks.build_task(client, "stack_blocks", 1, 0)  # stack 3 red blocks
    t = tasks.get_task("stack_blocks")
    state = tasks.read_state(client, s)
    assert not t.success(s, state)
    platform = state.poses["platform"][0]
    q = np.array([0, 0, 0, 1.0])

    def stack(names, offset=(0, 0), finger_gap_m=0.08):
        poses = dict(state.poses)
        for k, n in enumerate(names):
            z = PLATFORM_HEIGHT_M + (k + 0.5) * BLOCK_SIZE_M
            poses[n] = (np.array([platform[0] + offset[0], platform[1] + offset[1], z]), q)
        return tasks.ObjectState(poses, fingers_m=np.full(2, finger_gap_m / 2))

    assert t.success(s, stack(["block0", "block1", "block2"]))
    assert t.success(s, stack(["block0", "block1", "block2"], finger_gap_m=0.0)), "closed on nothing"
    assert not t.success(s, stack(["block0", "block1", "block2"], finger_gap_m=BLOCK_SIZE_M - 0.002)), "the top block still held"
    assert t.success(s, stack(["block3", "block1", "block0"], offset=(0.01, -0.01)))
    assert not t.success(s, stack(["block0", "block1"])), "only 2 of 3"
    assert not t.success(s, stack(["block0", "block1", "block4"])), "a distractor does not count"
    assert not t.success(s, stack(["block0", "block1", "block2"], offset=(0.2, 0))), "not on the platform"


class KeyframeRunner:
    """A minimal test-only executor: Cartesian straight lines through pybullet IK (in a kinematic
    copy of the Panda), sent as one multi-point trajectory to the world's arm controller."""

    def __init__(self, world):
        from rvt_ros.sim.panda import Panda

        self.world = world
        self.ik_client = pb.connect(pb.DIRECT)
        self.ik_panda = Panda(self.ik_client, physics=False)

    def close(self):
        pb.disconnect(self.ik_client)

    def ik(self, position, quaternion, seed):
        from rvt_ros.core import franka

        p = self.ik_panda
        tool = p.link_index[franka.TOOL_FRAME]
        q = np.asarray(seed, dtype=float)
        for _ in range(20):
            p.set_joint_positions(q, 0.04)
            q = np.array(pb.calculateInverseKinematics(
                p.body, tool, list(position), list(quaternion),
                lowerLimits=[*franka.Q_MIN, 0, 0], upperLimits=[*franka.Q_MAX, 0.04, 0.04],
                jointRanges=[*(franka.Q_MAX - franka.Q_MIN), 0.04, 0.04], restPoses=[*seed, 0.04, 0.04],
                maxNumIterations=100, residualThreshold=1e-6, physicsClientId=self.ik_client,
            )[:7])
            q = np.clip(q, franka.Q_MIN + 1e-4, franka.Q_MAX - 1e-4)
            p.set_joint_positions(q, 0.04)
            if np.linalg.norm(p.link_pose(franka.TOOL_FRAME)[:3, 3] - position) < 5e-4:
                break
        return q

    def run(self, keyframe):
        from scipy.spatial.transform import Rotation, Slerp

        from rvt_ros.core import franka
        from rvt_ros.sim.world import PHYSICS_HZ

        w = self.world
        q = w.snapshot().joint_position[:7]
        start = w.scene.panda.link_pose(franka.TOOL_FRAME)
        n = max(2, int(np.ceil(np.linalg.norm(keyframe.position - start[:3, 3]) / 0.02)))
        slerp = Slerp([0, 1], Rotation.from_matrix([start[:3, :3], Rotation.from_quat(keyframe.quaternion).as_matrix()]))
        times, points, t = [], [], 0.0
        for s in np.linspace(0, 1, n + 1)[1:]:
            q_next = self.ik(start[:3, 3] + s * (keyframe.position - start[:3, 3]), slerp(s).as_quat(), q)
            t += max(0.05, float(np.max(np.abs(q_next - q) / (0.5 * franka.DQ_MAX))))
            times.append(t)
            points.append(q_next)
            q = q_next
        w.arm.submit(franka.ARM_JOINTS, times, points, now_s=w.time_s)
        w.step(int(PHYSICS_HZ * (t + 0.3)))
        finger = franka.FINGER_MAX_M if keyframe.gripper_open else 0.0
        w.hand.submit(["panda_finger_joint1"], [0.9], [[finger]], now_s=w.time_s)
        w.step(PHYSICS_HZ)
        return np.linalg.norm(w.scene.panda.link_pose(franka.TOOL_FRAME)[:3, 3] - keyframe.position)


@pytest.mark.parametrize("variation", [0, 1])  # stack 2 / stack 3 red blocks
def test_stack_blocks_expert_solves_the_task(variation):
    from rvt_ros.sim.world import World

    world = World("stack_blocks", variation, seed=4)
    runner = KeyframeRunner(world)
    try:
        t = tasks.get_task("stack_blocks")
        keyframes = t.expert(world.scene.task, world.scene.object_state())
        assert len(keyframes) == 6 * (2 + variation)
        for kf in keyframes:
            assert np.isclose(np.linalg.norm(kf.quaternion), 1.0)
            assert set(kf.to_dict()) == {"position", "quaternion", "gripper_open", "ignore_collisions"}
        assert not world.scene.success()
        for kf in keyframes:
            err = runner.run(kf)
            assert err < 0.01 or kf.name.startswith(("grasp", "place")), f"{kf.name}: tool {err:.3f} m off"
        world.step(120)
        assert world.scene.success(), "the expert's keyframes stack the blocks"
    finally:
        runner.close()
        world.close()
