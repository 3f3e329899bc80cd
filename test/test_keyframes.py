"""Keyframe heuristic on synthetic joint signals (no bag, no physics)."""
from __future__ import annotations

import numpy as np

from rvt_ros.data.keyframes import KeyframeConfig, command_open, discover

DT = 1 / 120


def timeline(segments):
    """segments [(duration_s, arm_speed_rad_s, finger_speed_mps)] -> t, arm (T, 7), fingers (T, 2)."""
    t, arm, fin = [], [], []
    now = 0.0
    for dur, a, f in segments:
        for _ in range(int(round(dur / DT))):
            t.append(now)
            arm.append(np.full(7, a))
            fin.append(np.full(2, f))
            now += DT
    return np.array(t), np.array(arm), np.array(fin)


def test_stop_after_motion_is_a_keyframe_initial_rest_is_not():
    t, arm, fin = timeline([(1.0, 0, 0), (1.0, 0.5, 0), (0.5, 0, 0), (1.0, -0.3, 0), (0.5, 0, 0)])
    kfs = discover(t, arm, fin)
    assert [k.reason for k in kfs] == ["stop", "stop"]
    cfg = KeyframeConfig()
    assert abs(kfs[0].time_s - (2.0 + cfg.hold_s)) < 2 * DT and abs(kfs[1].time_s - (3.5 + cfg.hold_s)) < 2 * DT


def test_gripper_change_right_after_a_stop_merges_into_it():
    # move, settle, close the gripper at the settle moment (fingers move 0.8 s), hold, then move again
    t, arm, fin = timeline([(1.0, 0.5, 0), (0.2, 0, 0), (0.8, 0, -0.05), (0.5, 0, 0), (1.0, 0.5, 0), (0.5, 0, 0)])
    close_at = 1.0 + KeyframeConfig().hold_s
    kfs = discover(t, arm, fin, [(close_at, False)])
    assert [(k.reason, k.gripper_open) for k in kfs] == [("gripper", False), ("stop", False)]
    assert kfs[0].time_s > 2.0  # after the fingers stopped


def test_gripper_change_without_motion_and_last_frame():
    t, arm, fin = timeline([(1.0, 0, 0), (0.8, 0, 0.05), (0.4, 0, 0), (0.5, 0.4, 0)])
    kfs = discover(t, arm, fin, [(1.0, True)], initial_open=False)
    assert [(k.reason, k.gripper_open) for k in kfs] == [("gripper", True), ("last", True)]
    assert kfs[-1].index == len(t) - 1
    # a repeated command (open -> open) is no event
    assert discover(t[:200], arm[:200], fin[:200] * 0, [(1.0, True)], initial_open=True) == []


def test_a_short_pause_mid_motion_is_not_a_keyframe():
    t, arm, fin = timeline([(1.0, 0.5, 0), (0.05, 0, 0), (1.0, 0.5, 0), (0.5, 0, 0)])
    assert len(discover(t, arm, fin)) == 1


def test_command_open_threshold():
    assert command_open([0.04, 0.04]) and not command_open([0.0, 0.0])
