"""The physics world and the scene builder without ROS: determinism, mirrors, limits, grasping."""
from __future__ import annotations

import numpy as np
import pybullet as pb
import pytest

from rvt_ros.core import franka
from rvt_ros.sim.controller import TrajectoryError
from rvt_ros.sim.world import PHYSICS_HZ, World, build_scene


@pytest.fixture
def world():
    w = World("stack_blocks", 0, 0)
    yield w
    w.close()


def test_scene_is_deterministic_and_mirrors_follow_snapshots(world):
    world.arm.submit(franka.ARM_JOINTS, [1.0], [franka.Q_READY + 0.2], now_s=world.time_s)
    world.step(PHYSICS_HZ // 2)
    snap = world.snapshot()
    assert snap.time_s == pytest.approx(0.5)
    mirror_client = pb.connect(pb.DIRECT)
    try:
        mirror = build_scene(mirror_client, "stack_blocks", 0, 0, physics=False)
        fresh = mirror.snapshot(0.0)
        # Built identically: the same bodies and the same initial poses as the physics world had.
        other = pb.connect(pb.DIRECT)
        w0 = build_scene(other, "stack_blocks", 0, 0).snapshot(0.0)
        pb.disconnect(other)
        assert np.array_equal(fresh.object_poses, w0.object_poses)
        mirror.apply(snap)
        again = mirror.snapshot(snap.time_s)
        assert np.allclose(again.joint_position, snap.joint_position, atol=1e-12)
        assert np.allclose(again.object_poses, snap.object_poses, atol=1e-12)
        hand_w = world.scene.panda.link_pose(franka.HAND_FRAME)
        hand_m = mirror.panda.link_pose(franka.HAND_FRAME)
        assert np.allclose(hand_w, hand_m, atol=1e-9)
    finally:
        pb.disconnect(mirror_client)


def test_blocks_rest_and_reset_keeps_the_clock(world):
    world.step(PHYSICS_HZ)
    snap = world.snapshot()
    assert np.allclose(snap.object_poses[1:, 2], 0.025, atol=1e-3), "blocks rest on the table top"
    assert np.abs(snap.joint_position[:7] - franka.Q_READY).max() < 1e-3, "the arm holds Q_READY"
    t = world.time_s
    world.reset("stack_blocks", 3, 9)
    assert world.time_s == t and world.start_s == t
    assert world.episode()["description"] == "stack 2 maroon blocks"
    with pytest.raises(ValueError):
        world.reset("stack_blocks", 999, 0)
    world.reset("stack_blocks", 3, 9, restart_clock=True)  # in-process episodes: each from 0
    assert world.time_s == 0.0 and world.start_s == 0.0


def test_real_joint_limits_hold_in_physics(world):
    # A set point beyond the real limit (but inside the URDF's) is clipped by the robot model.
    world.scene.panda.command(np.r_[franka.Q_READY[:3], -0.01, franka.Q_READY[4:]], 0.04)
    pb.stepSimulation(physicsClientId=world.client)
    q = world.snapshot().joint_position
    assert q[3] <= franka.Q_MAX[3] + 1e-3
    with pytest.raises(TrajectoryError):
        world.arm.submit(franka.ARM_JOINTS, [2.0], [np.r_[franka.Q_READY[:3], -0.01, franka.Q_READY[4:]]], now_s=0)


def test_gripper_closes_on_a_block_with_coupled_fingers(world):
    """Teleport the hand around block0, close: the fingers stop at the block, symmetric."""
    scene = world.scene
    block = scene.task.body("block0").body_id
    pos, _ = pb.getBasePositionAndOrientation(block, physicsClientId=world.client)
    # Put the block between the open fingers instead of moving the arm there.
    grasp = scene.panda.link_pose(franka.TOOL_FRAME)
    hand = scene.panda.link_pose(franka.HAND_FRAME)
    yaw = np.arctan2(hand[1, 0], hand[0, 0])
    pb.resetBasePositionAndOrientation(block, grasp[:3, 3].tolist(), pb.getQuaternionFromEuler([0, 0, yaw]),
                                       physicsClientId=world.client)
    pb.changeDynamics(block, -1, mass=0.0, physicsClientId=world.client)  # held in place while we close
    world.hand.submit(["panda_finger_joint1"], [1.0], [[0.0]], now_s=world.time_s)
    world.step(PHYSICS_HZ * 3 // 2)
    snap = world.snapshot()
    f = snap.joint_position[7:9]
    assert f == pytest.approx([0.025, 0.025], abs=2e-3), "each finger stops at half the block width"
    assert abs(f[0] - f[1]) < 1e-3
    squeeze = np.abs(snap.joint_effort[7:9])
    assert np.all(squeeze > 1.0) and np.all(squeeze <= franka.GRIP_FORCE_N + 1e-6), squeeze


def test_grip_force_limit_is_the_hands():
    with pytest.raises(ValueError, match="grip force"):
        World(grip_force_n=500.0)
    w = World(grip_force_n=20.0)
    try:
        assert w.scene.panda.grip_force_n == 20.0
    finally:
        w.close()


def test_success_when_the_blocks_are_stacked(world):
    """Teleport 2 red blocks onto the platform: the physics world settles and reports success."""
    scene = world.scene
    assert not scene.success()
    platform = pb.getBasePositionAndOrientation(scene.task.body("platform").body_id, physicsClientId=world.client)[0]
    for k, name in enumerate(["block0", "block1"]):
        z = 0.005 + 0.025 + 0.05 * k + 0.001
        pb.resetBasePositionAndOrientation(scene.task.body(name).body_id, [platform[0], platform[1], z], [0, 0, 0, 1],
                                           physicsClientId=world.client)
    world.step(PHYSICS_HZ)
    assert scene.success()
    assert world.episode()["success"] is True


def test_the_arm_picks_and_lifts_a_block(world):
    """A full pick with the arm (pybullet's own IK, so this test depends on no other module):
    down over block0, close, lift 15 cm. The block comes along, held across its faces."""
    scene, panda = world.scene, world.scene.panda
    block = scene.task.body("block0").body_id
    pos, quat = pb.getBasePositionAndOrientation(block, physicsClientId=world.client)
    yaw = pb.getEulerFromQuaternion(quat)[2]
    tool = panda.link_index[franka.TOOL_FRAME]

    def ik(target):
        q = pb.calculateInverseKinematics(
            panda.body, tool, list(target), pb.getQuaternionFromEuler([np.pi, 0, yaw]),
            lowerLimits=[*franka.Q_MIN, 0, 0], upperLimits=[*franka.Q_MAX, 0.04, 0.04],
            jointRanges=[*(franka.Q_MAX - franka.Q_MIN), 0.04, 0.04], restPoses=[*franka.Q_READY, 0.04, 0.04],
            maxNumIterations=200, physicsClientId=world.client,
        )
        return np.array(q[:7])

    def move(target, duration_s):
        world.arm.submit(franka.ARM_JOINTS, [duration_s], [ik(target)], now_s=world.time_s)
        world.step(int(PHYSICS_HZ * (duration_s + 0.3)))

    above = np.array(pos) + [0, 0, 0.15]
    move(above, 2.0)
    move(np.array(pos), 1.5)
    assert np.linalg.norm(panda.link_pose(franka.TOOL_FRAME)[:3, 3] - pos) < 0.01
    world.hand.submit(["panda_finger_joint1"], [1.0], [[0.0]], now_s=world.time_s)
    world.step(PHYSICS_HZ * 3 // 2)
    assert world.snapshot().joint_position[7:9] == pytest.approx([0.025, 0.025], abs=2e-3)
    move(above, 2.0)
    lifted = pb.getBasePositionAndOrientation(block, physicsClientId=world.client)[0]
    assert lifted[2] > pos[2] + 0.14, "the block is lifted with the hand"
    assert np.hypot(lifted[0] - pos[0], lifted[1] - pos[1]) < 0.01, "without slipping sideways"


def _register_slider_task():
    """A test-only task with one articulated prop (a prismatic slider), to cover /sim/object_joints."""
    from rvt_ros.sim import tasks

    if "test_slider" in tasks.task_names():
        return

    class Slider(tasks.Task):
        name = "test_slider"

        def num_variations(self):
            return 1

        def descriptions(self, variation):
            return ["slide the box"]

        def build(self, client, variation, rng):
            col = pb.createCollisionShape(pb.GEOM_BOX, halfExtents=[0.02, 0.02, 0.02], physicsClientId=client)
            body = pb.createMultiBody(
                0, -1, -1, basePosition=[0.5, float(rng.uniform(-0.1, 0.1)), 0.02],
                linkMasses=[0.1], linkCollisionShapeIndices=[col], linkVisualShapeIndices=[-1],
                linkPositions=[[0, 0, 0]], linkOrientations=[[0, 0, 0, 1]], linkInertialFramePositions=[[0, 0, 0]],
                linkInertialFrameOrientations=[[0, 0, 0, 1]], linkParentIndices=[0],
                linkJointTypes=[pb.JOINT_PRISMATIC], linkJointAxis=[[1, 0, 0]], physicsClientId=client,
            )
            return [tasks.Body("slider", "slider", body, ("slider/slide",), (0,))], {}

        def success(self, scene, state):
            return state.joints["slider/slide"] > 0.05

    tasks.register(Slider)


def test_articulated_prop_joints_are_snapshotted_and_mirrored():
    _register_slider_task()
    w = World("test_slider", 0, 1)
    mirror_client = pb.connect(pb.DIRECT)
    try:
        body = w.scene.task.body("slider")
        pb.resetJointState(body.body_id, 0, 0.08, physicsClientId=w.client)
        snap = w.snapshot()
        assert snap.object_joint_names == ("slider/slide",)
        assert snap.object_joint_position == pytest.approx([0.08])
        assert w.scene.success() and w.episode()["object_joints"] == ["slider/slide"]
        mirror = build_scene(mirror_client, "test_slider", 0, 1, physics=False)
        mirror.apply(snap)
        assert mirror.snapshot(0).object_joint_position == pytest.approx([0.08])
    finally:
        pb.disconnect(mirror_client)
        w.close()
        from rvt_ros.sim import tasks

        tasks._REGISTRY.pop("test_slider", None)  # keep the suite as shipped for other tests


def test_gui_without_a_display_is_a_clear_error(monkeypatch):
    monkeypatch.delenv("DISPLAY", raising=False)
    with pytest.raises(RuntimeError, match="display"):
        World(gui=True)
