"""Fusion library: back-projection + crop on analytic scenes, and frame-set assembly (no ROS)."""
from __future__ import annotations

import numpy as np
import pytest
import torch
from fusion_scenes import TABLE, Box, camera_frames, intrinsics, look_at

from rvt_ros.core.workspace import VIEWS, Workspace
from rvt_ros.perception.fusion import CameraFrame, FrameSetAssembler, depth_is_empty, fuse
from rvt_ros.perception.render import OrthoRenderer, pixel_index

WS = Workspace.sim_table()
RED = Box((0.6, 0.1, 0.025), (0.025, 0.025, 0.025), (230, 20, 20))


def on_box_surface(points, box: Box, tol: float) -> np.ndarray:
    """(N,) bool: the point lies on the box's surface within tol."""
    d = np.abs(points - np.asarray(box.center)) - np.asarray(box.half)
    inside = np.all(d <= tol, axis=1)
    return inside & (np.max(d, axis=1) >= -tol)


def test_fused_points_lie_on_true_surfaces_and_inside_workspace():
    cloud = fuse(camera_frames([TABLE, RED]), WS)
    assert len(cloud) > 1000 and set(cloud.per_camera) == {"front", "left_shoulder", "right_shoulder", "wrist"}
    assert all(n > 0 for n in cloud.per_camera.values())
    assert cloud.points.dtype == np.float32 and cloud.colors.dtype == np.float32
    assert WS.contains(cloud.points).all()
    red = np.all(np.isclose(cloud.colors, np.array([230, 20, 20]) / 255, atol=1e-6), axis=1)
    assert red.sum() > 50
    assert on_box_surface(cloud.points[red], RED, 1e-4).all()
    table = ~red
    assert np.abs(cloud.points[table, 2]).max() < 1e-4  # the table top z = 0 (the cube starts 1 cm below)


def test_millimetre_depth_gives_the_same_cloud_within_a_millimetre():
    m = fuse(camera_frames([TABLE, RED]), WS)
    mm = fuse(camera_frames([TABLE, RED], millimetres=True), WS)
    assert abs(len(m) - len(mm)) < 0.01 * len(m)  # only pixels at the crop boundary may differ
    assert on_box_surface(mm.points[mm.colors[:, 1] < 0.1], RED, 1.5e-3).all()


def test_nan_only_depth_and_outside_points_give_an_empty_cloud():
    frames = camera_frames([TABLE, RED], names=("front",))
    frames[0].depth[:] = np.nan
    assert depth_is_empty(frames[0].depth)
    assert len(fuse(frames, WS)) == 0
    # a box far outside the cube, seen by a camera that sees nothing else
    far = Box((3.0, 0.0, 0.5), (0.2, 0.2, 0.2), (0, 255, 0))
    K, pose = intrinsics(32), look_at((3.0, 0.0, 1.5), (3.0, 0.0, 0.5), up=(1, 0, 0))
    from fusion_scenes import render_rgbd

    rgb, depth = render_rgbd([far], K, pose, 32)
    assert np.isfinite(depth).sum() > 100
    assert len(fuse([CameraFrame("front", 0.0, rgb, depth, K, pose)], WS)) == 0
    assert len(fuse([], WS)) == 0


def test_mismatched_images_are_a_clear_error():
    f = camera_frames([TABLE], names=("front",))[0]
    f.rgb = f.rgb[:10]
    with pytest.raises(ValueError, match="do not match"):
        fuse([f], WS)


def test_voxel_down_sampling_keeps_the_geometry():
    cloud = fuse(camera_frames([TABLE, RED], size=96), WS)
    down = fuse(camera_frames([TABLE, RED], size=96), WS, voxel_size_m=0.01)
    assert 0 < len(down) < len(cloud) / 2
    assert WS.contains(down.points, margin_m=1e-6).all()
    red = down.colors[:, 0] > 0.6
    assert np.linalg.norm(down.points[red].mean(0)[:2] - np.asarray(RED.center)[:2]) < 0.01


def test_fused_cloud_renders_block_colour_and_position_in_every_view():
    """End to end without ROS: cameras -> fuse -> render; project(block top centre) shows the block."""
    r = OrthoRenderer(WS, image_size=110)
    cloud = fuse(camera_frames([TABLE, RED], size=128), WS)
    views = r.render(torch.from_numpy(cloud.points), torch.from_numpy(cloud.colors))
    top_center = torch.tensor([[RED.center[0], RED.center[1], RED.center[2] + RED.half[2]]], dtype=torch.float32)
    uv, _ = r.project(top_center)
    col, row = pixel_index(uv[0, 0]).tolist()  # top view
    assert views[0, 0, row, col] > 0.8 and views[0, 1, row, col] < 0.2
    assert np.allclose(views[0, 4:, row, col].numpy(), top_center[0].numpy(), atol=r.pixel_size_m)
    # the side views see the block's sides at its centre height
    uv, _ = r.project(torch.tensor([RED.center], dtype=torch.float32))
    for v in range(1, 5):
        col, row = pixel_index(uv[v, 0]).tolist()
        if views[v, 3, row, col] >= 0 and views[v, 0, row, col] > 0.8:
            xyz = views[v, 4:, row, col].numpy()
            assert on_box_surface(xyz[None], RED, 1e-4).all(), VIEWS[v].name


# ------------------------------------------------------------------------------------ assembly
def _feed(a: FrameSetAssembler, name: str, stamp: float, now: float, color_stamp: float | None = None, pose=None):
    a.set_intrinsics(name, intrinsics(8))
    if pose is not None or not a._cams[name].poses:
        a.add_pose(name, stamp if pose is not None else 0.0, np.eye(4) if pose is None else pose)
    a.add_color(name, stamp if color_stamp is None else color_stamp, np.zeros((8, 8, 3), np.uint8), now)
    a.add_depth(name, stamp, np.ones((8, 8), np.float32), now)


def test_identical_stamps_make_one_set_per_stamp():
    a = FrameSetAssembler(["front", "wrist"], slop_s=0.01)
    _feed(a, "front", 1.0, 1.0)
    assert a.pop(1.0) is None  # wrist missing
    _feed(a, "wrist", 1.0, 1.0)
    s = a.pop(1.0)
    assert s is not None and s.stamp == 1.0 and s.cameras == ["front", "wrist"] and not s.partial
    assert a.pop(1.0) is None  # consumed
    _feed(a, "front", 1.2, 1.2)
    _feed(a, "wrist", 1.2, 1.2)
    assert a.pop(1.2).stamp == 1.2


def test_slop_pairs_close_stamps_and_refuses_far_ones():
    a = FrameSetAssembler(["a", "b"], slop_s=0.01)
    _feed(a, "a", 2.000, 2.0)
    _feed(a, "b", 2.030, 2.0)  # 30 ms apart: never mixed
    assert a.pop(2.05) is None
    _feed(a, "a", 2.034, 2.05)  # 4 ms from b's frame
    s = a.pop(2.05)
    assert s is not None
    assert s.stamp == pytest.approx(2.030) and s.spread_s == pytest.approx(0.004)  # the oldest member's stamp
    # colour and depth of one camera must match too
    _feed(a, "a", 3.0, 3.0, color_stamp=2.95)
    _feed(a, "b", 3.0, 3.0)
    assert a.pop(3.0) is None


def test_newest_set_wins_and_older_frames_are_dropped():
    a = FrameSetAssembler(["a", "b"], slop_s=0.001)
    for t in (1.0, 1.1, 1.2):
        _feed(a, "a", t, t)
        _feed(a, "b", t, t)
    assert a.pop(1.2).stamp == pytest.approx(1.2)
    assert a.pop(1.2) is None


def test_stale_camera_is_reported_and_partial_only_when_allowed():
    for allow in (False, True):
        a = FrameSetAssembler(["a", "b"], slop_s=0.01, stale_after_s=0.5, allow_partial=allow, start_s=0.0)
        _feed(a, "a", 0.1, 0.1)
        _feed(a, "b", 0.1, 0.1)
        assert a.pop(0.1) is not None
        _feed(a, "a", 0.9, 0.9)  # b stopped after 0.1
        h = a.health(0.9)
        assert h["cameras"]["b"]["state"] == "stale" and h["cameras"]["a"]["state"] == "ok"
        s = a.pop(0.9)
        if allow:
            assert h["state"] == "partial" and s is not None and s.partial and s.missing == ["b"] and s.cameras == ["a"]
        else:
            assert h["state"] == "waiting" and "b: stale" in h["message"] and s is None


def test_missing_camera_waits_during_start_up_then_goes_partial():
    a = FrameSetAssembler(["a", "b"], stale_after_s=1.0, allow_partial=True, start_s=0.0)
    _feed(a, "a", 0.2, 0.2)
    assert a.health(0.2)["cameras"]["b"]["state"] == "missing"
    assert a.pop(0.2) is None  # b may still be starting
    _feed(a, "a", 1.5, 1.5)
    s = a.pop(1.5)
    assert s is not None and s.missing == ["b"]


def test_old_sets_are_dropped_as_stale():
    a = FrameSetAssembler(["a"], stale_after_s=0.5)
    _feed(a, "a", 1.0, 3.0)  # received at 3.0, stamped 1.0
    assert a.pop(3.0) is None and a.dropped_stale == 1


def test_moving_camera_needs_a_pose_of_the_same_stamp():
    a = FrameSetAssembler(["wrist"], slop_s=0.01)
    p1, p2 = np.eye(4), np.eye(4)
    p2[0, 3] = 0.1
    a.set_intrinsics("wrist", intrinsics(8))
    a.add_pose("wrist", 1.0, p1)
    a.add_pose("wrist", 1.2, p2)  # the pose changed: it is a moving camera now
    a.add_color("wrist", 1.4, np.zeros((8, 8, 3), np.uint8), 1.4)
    a.add_depth("wrist", 1.4, np.ones((8, 8), np.float32), 1.4)
    assert a.pop(1.4) is None  # no pose at 1.4 yet
    p3 = np.eye(4)
    p3[0, 3] = 0.2
    a.add_pose("wrist", 1.4, p3)
    s = a.pop(1.4)
    assert s is not None and s.frames[0].pose[0, 3] == pytest.approx(0.2)


def test_unknown_camera_and_bad_config():
    with pytest.raises(ValueError):
        FrameSetAssembler([])
    a = FrameSetAssembler(["a"])
    with pytest.raises(KeyError, match="unknown camera"):
        a.add_depth("zz", 0.0, np.ones((2, 2), np.float32))


def test_camera_with_per_frame_poses_waits_for_its_pose_even_before_it_moves():
    """camera_node sends a pose with every frame: an image never takes an older pose, even while the
    pose has not changed yet (the arm may start moving at exactly this frame)."""
    a = FrameSetAssembler(["wrist"], slop_s=0.01)
    a.set_intrinsics("wrist", intrinsics(8))
    for t in (1.0, 1.2):
        a.add_color("wrist", t, np.zeros((8, 8, 3), np.uint8), t)
        a.add_depth("wrist", t, np.ones((8, 8), np.float32), t)
        a.add_pose("wrist", t, np.eye(4))
        assert a.pop(t) is not None
    a.add_color("wrist", 1.4, np.zeros((8, 8, 3), np.uint8), 1.4)
    a.add_depth("wrist", 1.4, np.ones((8, 8), np.float32), 1.4)
    assert a.pop(1.4) is None  # the pose of 1.4 has not arrived
    moved = np.eye(4)
    moved[2, 3] = 0.05
    a.add_pose("wrist", 1.4, moved)
    assert a.pop(1.4).frames[0].pose[2, 3] == pytest.approx(0.05)


def test_fixed_camera_with_one_latched_pose_uses_it_for_every_frame():
    a = FrameSetAssembler(["front"], slop_s=0.01)
    a.set_intrinsics("front", intrinsics(8))
    a.add_pose("front", 0.0, np.eye(4))
    for t in (5.0, 6.0, 7.0):
        a.add_color("front", t, np.zeros((8, 8, 3), np.uint8), t)
        a.add_depth("front", t, np.ones((8, 8), np.float32), t)
        assert a.pop(t).stamp == t
