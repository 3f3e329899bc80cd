"""The joint_trajectory_controller emulation without ROS: validation and interpolation in sim time."""
from __future__ import annotations

import numpy as np
import pytest

from rvt_ros.core import franka
from rvt_ros.sim.controller import ARM, HAND, JointTrajectoryController, TrajectoryError

Q0 = franka.Q_READY


def arm():
    return JointTrajectoryController(ARM, Q0)


@pytest.mark.parametrize(
    "kwargs, reason",
    [
        (dict(joint_names=[*franka.ARM_JOINTS[:6], "bogus"], times_s=[1.0], positions=[Q0]), "unknown joint"),
        (dict(joint_names=list(franka.ARM_JOINTS[:6]), times_s=[1.0], positions=[Q0[:6]]), "missing joints"),
        (dict(joint_names=[*franka.ARM_JOINTS[:6], franka.ARM_JOINTS[0]], times_s=[1.0], positions=[Q0]), "duplicate"),
        (dict(joint_names=franka.ARM_JOINTS, times_s=[], positions=[]), "no points"),
        (dict(joint_names=franka.ARM_JOINTS, times_s=[1.0], positions=[Q0[:5]]), "every point needs"),
        (dict(joint_names=franka.ARM_JOINTS, times_s=[1.0], positions=[np.where(np.arange(7) == 2, np.nan, Q0)]), "NaN"),
        (dict(joint_names=franka.ARM_JOINTS, times_s=[float("nan")], positions=[Q0]), "NaN"),
        (dict(joint_names=franka.ARM_JOINTS, times_s=[1.0, 1.0], positions=[Q0, Q0]), "not increasing"),
        (dict(joint_names=franka.ARM_JOINTS, times_s=[2.0, 1.0], positions=[Q0, Q0]), "not increasing"),
        (dict(joint_names=franka.ARM_JOINTS, times_s=[-1.0], positions=[Q0]), "negative"),
        (dict(joint_names=franka.ARM_JOINTS, times_s=[1.0], positions=[Q0 + np.eye(7)[3] * 2.3]), "beyond its limits"),
        (dict(joint_names=franka.ARM_JOINTS, times_s=[1.0, 1.1], positions=[Q0, Q0 + 0.5]), "speed limit"),
        (dict(joint_names=franka.ARM_JOINTS, times_s=[1.0], positions=[Q0], velocities=[np.full(7, 3.0)]), "velocity"),
    ],
)
def test_validation_rejects(kwargs, reason):
    c = arm()
    with pytest.raises(TrajectoryError, match=reason):
        c.submit(**kwargs, now_s=0.0)
    q, dq = c.sample(5.0)
    assert np.allclose(q, Q0) and np.allclose(dq, 0), "a rejected trajectory changes nothing"


def test_first_segment_speed_and_jump_are_checked():
    c = arm()
    with pytest.raises(TrajectoryError, match="speed limit"):
        c.submit(franka.ARM_JOINTS, [0.1], [Q0 + 0.5], now_s=0.0)
    with pytest.raises(TrajectoryError, match="give it time"):
        c.submit(franka.ARM_JOINTS, [0.0, 1.0], [Q0 + 0.2, Q0 + 0.3], now_s=0.0)
    c.submit(franka.ARM_JOINTS, [0.0, 1.0], [Q0 + 0.001, Q0 + 0.3], now_s=0.0)  # a tiny jump is fine


def test_linear_interpolation_in_sim_time_and_name_order():
    c = arm()
    goal = Q0 + np.linspace(0.1, 0.4, 7)
    order = [3, 1, 0, 6, 5, 4, 2]
    c.submit([franka.ARM_JOINTS[i] for i in order], [2.0], [goal[order]], now_s=10.0)
    assert np.allclose(c.sample(10.0)[0], Q0)
    q, dq = c.sample(11.0)
    assert np.allclose(q, (Q0 + goal) / 2)
    assert np.allclose(dq, (goal - Q0) / 2)
    assert np.allclose(c.sample(12.0)[0], goal) and np.allclose(c.sample(99.0)[0], goal)
    assert c.end_s == pytest.approx(12.0)


def test_header_stamp_delays_the_start():
    c = arm()
    goal = Q0 + 0.2
    c.submit(franka.ARM_JOINTS, [1.0], [goal], start_s=5.0, now_s=2.0)
    assert np.allclose(c.sample(4.9)[0], Q0), "holds until the stamped start"
    assert np.allclose(c.sample(5.5)[0], Q0 + 0.1)
    assert np.allclose(c.sample(6.0)[0], goal)


@pytest.mark.parametrize("with_acc", [False, True])
def test_hermite_interpolation_meets_the_points(with_acc):
    c = arm()
    q1, q2 = Q0 + 0.2, Q0 + 0.4
    v1 = np.full(7, 0.3)
    acc = [np.full(7, 0.5), np.zeros(7)] if with_acc else None
    c.submit(franka.ARM_JOINTS, [1.0, 2.0], [q1, q2], velocities=[v1, np.zeros(7)], accelerations=acc, now_s=0.0)
    q, dq = c.sample(1.0)
    assert np.allclose(q, q1) and np.allclose(dq, v1)
    # Finite differences agree with the returned velocity, and the path is continuous.
    for t in (0.3, 1.0 - 1e-6, 1.5):
        eps = 1e-6
        fd = (c.sample(t + eps)[0] - c.sample(t - eps)[0]) / (2 * eps)
        assert np.allclose(fd, c.sample(t)[1], atol=1e-4)
    assert np.allclose(c.sample(2.0)[0], q2)


def test_hand_is_coupled_and_limited():
    c = JointTrajectoryController(HAND, np.full(2, 0.04))
    c.submit(["panda_finger_joint1"], [1.0], [[0.0]], now_s=0.0)
    assert np.allclose(c.sample(1.0)[0], [0.0, 0.0])
    with pytest.raises(TrajectoryError, match="equal"):
        c.submit(list(franka.FINGER_JOINTS), [2.0], [[0.01, 0.03]], now_s=1.0)
    with pytest.raises(TrajectoryError, match="limits"):
        c.submit(["panda_finger_joint2"], [2.0], [[0.05]], now_s=1.0)
    with pytest.raises(TrajectoryError, match="speed limit"):
        c.submit(["panda_finger_joint2"], [0.1], [[0.04]], now_s=1.0)
    with pytest.raises(TrajectoryError, match="unknown"):
        c.submit(["panda_joint1"], [1.0], [[0.0]], now_s=1.0)
