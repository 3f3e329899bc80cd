"""The camera library without ROS: conventions, intrinsics, the mirror against the physics world."""
from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from rvt_ros.core import franka
from rvt_ros.perception import depth_to_points
from rvt_ros.sim.camera import CAMERA_NAMES, camera_specs, look_at, render_frames
from rvt_ros.sim.mirror import Mirror
from rvt_ros.sim.world import PHYSICS_HZ, World


@pytest.fixture
def world():
    w = World("stack_blocks", 2, 5)
    yield w
    w.close()


def test_look_at_is_an_optical_frame():
    T = look_at((1.0, 0.0, 0.5), (0.0, 0.0, 0.5))
    assert np.allclose(T[:3, 2], [-1, 0, 0]), "z looks at the target"
    assert np.allclose(T[:3, 1], [0, 0, -1]), "y points down"
    assert np.allclose(T[:3, 0], [0, 1, 0]), "x points right (the robot's left, seen from the front)"
    assert np.allclose(T[:3, :3] @ T[:3, :3].T, np.eye(3)) and np.linalg.det(T[:3, :3]) == pytest.approx(1)


def test_specs_subsets_and_sizes():
    assert [s.name for s in camera_specs()] == list(CAMERA_NAMES)
    (w,) = camera_specs(["wrist"], width=64, height=48)
    K = w.intrinsics()
    assert (w.width, w.height) == (64, 48) and K[0, 2] == 32 and K[1, 2] == 23 and K[0, 0] == K[1, 1]
    with pytest.raises(ValueError, match="unknown cameras"):
        camera_specs(["front", "ceiling"])


def test_in_process_render_back_projects_the_table_exactly(world):
    world.step(PHYSICS_HZ // 4)
    specs = camera_specs(width=96, height=80)  # non-square too
    frames = render_frames(world.scene, specs, world.time_s)
    same = world.frames(specs)  # the in-process tools' shortcut
    assert np.array_equal(np.nan_to_num(same["front"].depth), np.nan_to_num(frames["front"].depth))
    for spec in specs:
        f = frames[spec.name]
        assert f.rgb.shape == (80, 96, 3) and f.rgb.dtype == np.uint8 and f.depth.dtype == np.float32
        p = depth_to_points(f.depth, f.K, f.pose).reshape(-1, 3)
        p = p[~np.isnan(p[:, 2])]
        table = p[(np.abs(p[:, 2]) < 0.02) & (np.hypot(p[:, 0], p[:, 1]) > 0.2) & (p[:, 0] < 0.95) & (np.abs(p[:, 1]) < 0.85)]
        for b, row in zip(world.scene.task.bodies, world.snapshot().object_poses):
            table = table[np.hypot(table[:, 0] - row[0], table[:, 1] - row[1]) > (0.095 if b.kind == "platform" else 0.045)]
        assert len(table) > 500
        assert np.abs(table[:, 2]).max() < 1e-3, spec.name
    assert np.isnan(frames["front"].depth).any(), "no return beyond the table is NaN"


def test_mirror_renders_what_the_physics_world_renders(world):
    world.arm.submit(franka.ARM_JOINTS, [1.0], [franka.Q_READY + 0.25], now_s=world.time_s)
    world.step(PHYSICS_HZ // 2)
    snap = world.snapshot()
    specs = camera_specs()
    direct = render_frames(world.scene, specs, snap.time_s)
    mirror = Mirror()
    try:
        assert mirror.ensure("stack_blocks", 2, 5, world.start_s)
        assert not mirror.ensure("stack_blocks", 2, 5, world.start_s), "no rebuild for the same episode"
        mirrored = mirror.render(snap, specs)
        with pytest.raises(ValueError):
            mirror.ensure("stack_blocks", 999, 5, 1.0)
        assert mirror.scene is not None, "a refused episode keeps the old scene"
    finally:
        mirror.close()
    for name in CAMERA_NAMES:
        a, b = direct[name], mirrored[name]
        assert a.stamp_s == b.stamp_s == snap.time_s
        assert np.allclose(a.pose, b.pose, atol=1e-9)
        assert np.array_equal(np.isnan(a.depth), np.isnan(b.depth))
        assert np.nanmax(np.abs(a.depth - b.depth)) < 1e-5
        assert np.mean(a.rgb != b.rgb) < 0.001


def test_mirror_in_two_processes_renders_the_same_frames(world):
    """A helper process renders half the cameras: the frames equal one process's, a rebuild reaches
    the helper, an error there is raised here without the next render getting a stale reply, and
    when the helper dies this process renders its share."""
    world.step(PHYSICS_HZ // 4)
    snap, specs = world.snapshot(), camera_specs()
    one, two = Mirror(), Mirror(processes=2)
    try:
        for m in (one, two):
            m.ensure("stack_blocks", 2, 5, world.start_s)
        a, b = one.render(snap, specs), two.render(snap, specs)
        assert list(b) == list(CAMERA_NAMES) and len(two.helpers) == 1
        for name in CAMERA_NAMES:
            assert np.array_equal(a[name].rgb, b[name].rgb) and np.array_equal(a[name].depth, b[name].depth, equal_nan=True)
        bad = dataclasses.replace(snap, object_poses=snap.object_poses[:1])
        with pytest.raises(ValueError, match="object poses"):
            two.render(bad, specs)
        assert np.array_equal(two.render(snap, specs)["left_shoulder"].rgb, a["left_shoulder"].rgb)
        other = World("open_drawer", 0, 3)
        try:
            other_snap = other.snapshot()
            direct = render_frames(other.scene, specs, other_snap.time_s)
        finally:
            other.close()
        assert two.ensure("open_drawer", 0, 3, 0.0)
        moved = two.render(other_snap, specs)
        for name in CAMERA_NAMES:
            assert np.mean(moved[name].rgb != direct[name].rgb) < 0.001, "the helper rebuilt the scene"
        two.helpers[0].process.kill()
        two.helpers[0].process.join()
        alone = two.render(other_snap, specs)
        assert not two.helpers, "a dead helper is dropped"
        assert all(np.array_equal(alone[n].rgb, moved[n].rgb) for n in CAMERA_NAMES)
    finally:
        one.close()
        two.close()


def test_simple_robot_visual_has_the_same_kinematics_and_nearly_the_same_images():
    import pybullet as pb

    from rvt_ros.sim.world import build_scene

    clients = [pb.connect(pb.DIRECT) for _ in range(2)]
    try:
        scenes = [build_scene(c, "stack_blocks", 0, 0, physics=False, robot_visual=v) for c, v in zip(clients, ("simple", "full"))]
        q = franka.Q_READY + 0.3
        for s in scenes:
            s.panda.set_joint_positions(q, 0.02)
        for link in (franka.HAND_FRAME, franka.TOOL_FRAME, "panda_leftfinger"):
            assert np.allclose(scenes[0].panda.link_pose(link), scenes[1].panda.link_pose(link), atol=1e-12)
        specs = camera_specs()
        a, b = (render_frames(s, specs, 0.0) for s in scenes)
        for name in CAMERA_NAMES:
            da, db = np.nan_to_num(a[name].depth, nan=9.0), np.nan_to_num(b[name].depth, nan=9.0)
            assert np.mean(np.abs(da - db) > 0.01) < 0.05, name  # the robot's silhouette only
    finally:
        for c in clients:
            pb.disconnect(c)
