"""SE(3) augmentation (rvt_ros.data.augmentation): cloud and action move together, ranges, the action
stays in the workspace, yaw is canonicalized (a held move follows its grasp instead), and the rendered
target moves with the cloud."""
from __future__ import annotations

import numpy as np
import pytest
import torch
from scipy.spatial.transform import Rotation

from rvt_ros.core.workspace import Workspace
from rvt_ros.data.augmentation import AugmentationConfig, augment, transform_points
from rvt_ros.perception.render import OrthoRenderer
from rvt_ros.policy.rotation import euler_deg_to_quat, flip_about_tool_z, geodesic_deg, quat_to_euler_deg

WS = Workspace.sim_table()


def _cloud(rng, n=500):
    return (WS.lower + rng.uniform(0.1, 0.55, (n, 3))).astype(np.float32)


def test_cloud_and_action_move_rigidly_together():
    rng = np.random.default_rng(1)
    points = _cloud(rng)
    position = np.array([0.5, 0.05, 0.1])
    quat = euler_deg_to_quat([180.0, 0.0, 30.0])  # top-down grasp, yaw 30
    cloud = np.vstack([points, position[None]]).astype(np.float32)  # a marker point at the target
    out = augment(cloud, position, quat, WS, np.random.default_rng(7))
    assert out.points.dtype == torch.float32 and out.points.shape == (len(cloud), 3)
    np.testing.assert_allclose(out.points[-1].numpy(), out.position, atol=1e-6)
    # rigid: pairwise distances are kept
    d0 = np.linalg.norm(cloud[:50, None] - cloud[None, :50], axis=-1)
    d1 = np.linalg.norm(out.points[:50, None].numpy() - out.points[None, :50].numpy(), axis=-1)
    np.testing.assert_allclose(d1, d0, atol=2e-6)
    # the explicit formula: Rz(yaw) (p - c) + c + t
    a = np.radians(out.yaw_deg)
    R = np.array([[np.cos(a), -np.sin(a), 0], [np.sin(a), np.cos(a), 0], [0, 0, 1]])
    ref = (cloud - np.array(WS.center)) @ R.T + np.array(WS.center) + out.translation_m
    np.testing.assert_allclose(out.points.numpy(), ref, atol=1e-6)
    # the orientation turned by the same yaw (up to the gripper's 180-degree symmetry)
    turned = (Rotation.from_euler("z", out.yaw_deg, degrees=True) * Rotation.from_quat(quat)).as_quat()
    err = min(geodesic_deg(out.quaternion, turned), geodesic_deg(out.quaternion, flip_about_tool_z(turned)))
    assert err < 1e-6
    assert out.yaw_deg != 0 and np.any(out.translation_m != 0)


def test_ranges_workspace_and_canonical_yaw():
    rng = np.random.default_rng(0)
    cfg = AugmentationConfig()
    yaws, translations = [], []
    corner = WS.upper - 0.01  # a target in a corner of the cube: most transforms push it out
    for k in range(300):
        position = corner if k % 3 == 0 else WS.lower + rng.uniform(0, WS.size, 3)
        quat = euler_deg_to_quat([180.0, rng.uniform(-30, 30), rng.uniform(-90, 90)])
        out = augment(np.zeros((1, 3), np.float32), position, quat, WS, rng, cfg)
        assert np.all(out.position >= WS.lower - 1e-9) and np.all(out.position <= WS.upper + 1e-9)
        assert abs(quat_to_euler_deg(out.quaternion)[2]) <= 90 + 1e-6  # canonical yaw
        assert out.quaternion[3] >= 0
        yaws.append(out.yaw_deg)
        translations.append(out.translation_m)
    yaws, translations = np.array(yaws), np.array(translations)
    assert np.abs(yaws).max() <= 45 and np.abs(yaws).max() > 40  # uses the range
    assert np.abs(translations).max() <= 0.125 + 1e-12 and np.abs(translations).max() > 0.11
    # margin: the target stays that far inside
    out = augment(np.zeros((1, 3)), corner, euler_deg_to_quat([180, 0, 0]), WS, rng, AugmentationConfig(margin_m=0.05, max_tries=1))
    assert np.all(out.position <= WS.upper - 0.05 + 1e-9)


def test_clipping_after_max_tries():
    # one try, a target at the cube's corner: almost every draw leaves the cube, so it is clipped
    rng = np.random.default_rng(3)
    clipped = [augment(np.zeros((1, 3)), WS.upper, euler_deg_to_quat([180, 0, 0]), WS, rng, AugmentationConfig(max_tries=1)) for _ in range(20)]
    assert any(o.clipped for o in clipped)
    for o in clipped:
        assert np.all(o.position <= WS.upper + 1e-9) and np.all(o.position >= WS.lower - 1e-9)


def test_deterministic_and_identity_without_ranges():
    points = _cloud(np.random.default_rng(2))
    q = euler_deg_to_quat([180.0, 10.0, -20.0])
    a = augment(points, [0.5, 0, 0.1], q, WS, np.random.default_rng(5))
    b = augment(points, [0.5, 0, 0.1], q, WS, np.random.default_rng(5))
    torch.testing.assert_close(a.points, b.points, rtol=0, atol=0)
    np.testing.assert_array_equal(a.position, b.position)
    none = augment(points, [0.5, 0, 0.1], q, WS, np.random.default_rng(5), AugmentationConfig.none())
    np.testing.assert_allclose(none.points.numpy(), points, atol=1e-7)
    np.testing.assert_allclose(none.position, [0.5, 0, 0.1])
    assert geodesic_deg(none.quaternion, q) < 1e-6
    with pytest.raises(ValueError):
        AugmentationConfig(translation_m=-1)


def test_rendered_target_pixel_follows_the_cloud():
    """A blob rendered after augmentation lands where the augmented target projects."""
    renderer = OrthoRenderer(WS, image_size=110)
    rng = np.random.default_rng(4)
    position = np.array([0.55, 0.1, 0.08])
    blob = (position + rng.normal(0, 0.003, (400, 3))).astype(np.float32)
    out = augment(blob, position, euler_deg_to_quat([180, 0, 0]), WS, np.random.default_rng(11))
    views = renderer.render(out.points, torch.full((400, 3), 0.5))
    uv, _ = renderer.project(torch.as_tensor(out.position[None], dtype=torch.float32))
    for v in range(renderer.num_views):
        hit = torch.nonzero(views[v, 3] >= 0).float()  # (row, col) of filled pixels
        centre = hit.mean(0).flip(0)  # -> (col, row)
        assert torch.linalg.norm(centre - uv[v, 0]) < 1.5, (v, centre, uv[v, 0])
    assert np.linalg.norm(out.position - position) > 0.01  # it really moved
    moved = transform_points(position[None], out.translation_m, out.yaw_deg, WS.center)
    np.testing.assert_allclose(moved[0].numpy(), out.position, atol=1e-6)


def test_a_held_turn_keeps_its_direction_under_yaw():
    # turn_tap: the lever grasped at yaw -15 and turned clockwise by 60 degrees, the scene turned by -30
    from rvt_ros.data.augmentation import held_label, label

    grasp, turn = euler_deg_to_quat([180, 0, -15]), euler_deg_to_quat([180, 0, -75])
    yaw = lambda q: quat_to_euler_deg(q)[2]  # noqa: E731
    assert yaw(label(turn, -30.0)) == pytest.approx(75.0)  # canonical: +120 degrees the other way
    held = label(turn, -30.0, [grasp])
    assert yaw(held) == pytest.approx(-105.0)  # continuous with the grasp (-45): the same -60 turn
    assert geodesic_deg(held, label(grasp, -30.0)) == pytest.approx(60.0)
    # letting go there keeps it; with the gripper open again the label is canonical
    assert yaw(held_label([grasp, turn], turn, -30.0)) == pytest.approx(-105.0)
    assert yaw(label(turn, -30.0, [])) == pytest.approx(75.0)
    # the old rule, kept for the runs trained with it
    assert yaw(label(turn, -30.0, [grasp], AugmentationConfig(follow_held_yaw=False))) == pytest.approx(75.0)
    # a grasp across the canonical boundary flips the whole held sequence with it
    assert yaw(label(turn, 110.0, [grasp])) == pytest.approx(-145.0)
    assert geodesic_deg(label(turn, 110.0, [grasp]), label(grasp, 110.0)) == pytest.approx(60.0)
    # inside augment, the same label
    rng = np.random.default_rng(0)
    cfg = AugmentationConfig(translation_m=0.0, yaw_deg=45.0)
    for _ in range(20):
        out = augment(np.zeros((1, 3)), WS.center, turn, WS, rng, cfg, [grasp])
        assert np.allclose(out.quaternion, label(turn, out.yaw_deg, [grasp]))
        assert geodesic_deg(out.quaternion, label(grasp, out.yaw_deg)) == pytest.approx(60.0)
