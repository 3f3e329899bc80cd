"""Rotation coding: extrinsic xyz Euler, bin = round((a+180)/5) mod 72, yaw canonicalization."""
import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from rvt_ros.policy import rotation as rot


def random_quats(n, seed=0, max_pitch_deg=60.0):
    rng = np.random.default_rng(seed)
    euler = np.stack(
        [rng.uniform(-180, 180, n), rng.uniform(-max_pitch_deg, max_pitch_deg, n), rng.uniform(-180, 180, n)], axis=1
    )
    return Rotation.from_euler("xyz", euler, degrees=True).as_quat()


def test_bin_convention():
    assert rot.angle_to_bin(-180.0) == 0
    assert rot.angle_to_bin(180.0) == 0  # +-180 is the same bin centre
    assert rot.angle_to_bin(0.0) == 36
    assert rot.angle_to_bin(2.4) == 36 and rot.angle_to_bin(2.6) == 37
    assert rot.angle_to_bin(177.6) == 0  # wraps
    assert rot.bin_to_angle(36) == 0.0 and rot.bin_to_angle(0) == -180.0
    np.testing.assert_array_equal(rot.angle_to_bin(rot.bin_to_angle(np.arange(72))), np.arange(72))
    with pytest.raises(ValueError):
        rot.bin_to_angle(72)


def test_extrinsic_xyz_is_scipy_convention():
    q = rot.euler_deg_to_quat([10.0, 20.0, 30.0])
    expected = Rotation.from_matrix(
        Rotation.from_euler("z", 30, degrees=True).as_matrix()
        @ Rotation.from_euler("y", 20, degrees=True).as_matrix()
        @ Rotation.from_euler("x", 10, degrees=True).as_matrix()
    ).as_quat()
    assert rot.geodesic_deg(q, expected) < 1e-6


def test_quat_bins_quat_round_trip_away_from_gimbal_lock():
    q = random_quats(5000, seed=1)
    back = rot.bins_to_quat(rot.quat_to_bins(q))
    err = rot.geodesic_deg(q, back)
    # each Euler angle is off by at most half a bin (2.5 deg) ...
    e1, e2 = rot.quat_to_euler_deg(q), rot.quat_to_euler_deg(back)
    per_axis = np.abs((e1 - e2 + 180) % 360 - 180)
    assert per_axis.max() <= 2.5 + 1e-6
    # ... so the geodesic error is bounded by the three half-bins composed: the roll and yaw axes
    # lean together by sin(pitch), |err|^2 <= h^2 (3 + 2 |sin pitch|) with h = 2.5 deg (to first order)
    bound = 2.5 * np.sqrt(3 + 2 * np.abs(np.sin(np.radians(e1[:, 1]))))
    assert np.all(err <= bound * 1.01)
    assert np.median(err) < 2.5
    # bins -> quat -> bins is exact
    bins = rot.quat_to_bins(q)
    np.testing.assert_array_equal(rot.quat_to_bins(rot.bins_to_quat(bins)), bins)


def test_bin_centre_quaternions_round_trip_exactly():
    rng = np.random.default_rng(2)
    bins = np.stack([rng.integers(0, 72, 500), rng.integers(24, 49, 500), rng.integers(0, 72, 500)], axis=1)
    q = rot.bins_to_quat(bins)
    assert rot.geodesic_deg(q, rot.bins_to_quat(rot.quat_to_bins(q))).max() < 1e-6


def test_canonicalize_yaw_top_down():
    # gripper pointing down (roll 180) with yaw 150: the same grasp as yaw -30
    q = rot.euler_deg_to_quat([180.0, 0.0, 150.0])
    c = rot.canonicalize_yaw(q)
    e = rot.quat_to_euler_deg(c)
    assert abs(e[2] - (-30.0)) < 1e-6
    # the canonical pose is the same gripper pose up to the 180-degree symmetry
    assert abs(rot.geodesic_deg(c, q) - 180.0) < 1e-6
    # already canonical: unchanged (up to sign)
    q2 = rot.euler_deg_to_quat([180.0, 0.0, 40.0])
    assert rot.geodesic_deg(rot.canonicalize_yaw(q2), q2) < 1e-6


def test_canonicalize_yaw_is_idempotent_and_picks_smaller_yaw():
    q = random_quats(500, seed=3)
    c = rot.canonicalize_yaw(q)
    np.testing.assert_allclose(rot.canonicalize_yaw(c), c, atol=1e-9)
    yaw_c = np.abs(rot.quat_to_euler_deg(c)[:, 2])
    yaw_f = np.abs(rot.quat_to_euler_deg(rot.flip_about_tool_z(c))[:, 2])
    assert np.all(yaw_c <= yaw_f + 1e-9)
    d = rot.geodesic_deg(c, q)
    assert np.all((d < 1e-6) | (np.abs(d - 180) < 1e-6))
