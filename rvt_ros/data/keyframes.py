"""Keyframe discovery for demonstrations without /rvt/action (teleop, other recorders). No ROS here.

The heuristic of RVT's lineage (PerAct / C2F-ARM), with the executor's own notion of "settled":
a keyframe is a moment when the arm has been still (every arm joint slower than `still_rad_s`) and
the fingers stopped (slower than `finger_still_mps`) for `hold_s`, after the arm moved or the
gripper command changed since the previous keyframe; plus the last frame when anything happened after
the last keyframe. The executor sends the gripper goal only once the arm settles, so an action that
changes the gripper produces an arm stop and, a moment later, a gripper stop with the same pose: a
gripper command change within `merge_s` after a stop with no arm motion in between replaces that stop (the
keyframe then carries the new gripper state). Thresholds default to ExecutorConfig / GripperConfig.

    kfs = discover(times_s, arm_velocity, finger_velocity, gripper_commands, KeyframeConfig())
    # -> [HeuristicKeyframe(index, time_s, gripper_open, reason)], in time order
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from rvt_ros.control.executor import ExecutorConfig
from rvt_ros.control.gripper import GripperConfig
from rvt_ros.core import franka


@dataclass(frozen=True)
class KeyframeConfig:
    """still_rad_s / hold_s: the executor's settle rule; finger_still_mps: the gripper's; a joint
    faster than moving_factor * still_rad_s counts as motion; merge_s: see the module docstring;
    open_threshold_m: a hand command whose final finger position is above this opens the gripper."""

    still_rad_s: float = ExecutorConfig.still_rad_s
    hold_s: float = ExecutorConfig.hold_s
    finger_still_mps: float = GripperConfig.still_mps
    moving_factor: float = 2.0
    merge_s: float = 0.5
    open_threshold_m: float = 0.5 * (franka.FINGER_MIN_M + franka.FINGER_MAX_M)


@dataclass
class HeuristicKeyframe:
    index: int  # into the joint-state series
    time_s: float
    gripper_open: bool  # the commanded gripper state at this keyframe
    reason: str  # "stop" | "gripper" | "last"


def command_open(final_positions_m, cfg: KeyframeConfig = KeyframeConfig()) -> bool:
    """A hand trajectory's last point (finger positions, m) -> True when it opens the gripper."""
    return float(np.mean(final_positions_m)) > cfg.open_threshold_m


def discover(times_s, arm_velocity, finger_velocity, gripper_commands=(), cfg: KeyframeConfig = KeyframeConfig(),
             initial_open: bool = True) -> list[HeuristicKeyframe]:
    """times_s (T,) increasing; arm_velocity (T, 7) rad/s; finger_velocity (T, 2) m/s;
    gripper_commands [(time_s, open)] sorted by time; initial_open: the gripper state before any command."""
    t = np.asarray(times_s, dtype=float)
    dq = np.abs(np.asarray(arm_velocity, dtype=float)).max(axis=1) if len(t) else np.zeros(0)
    dv = np.abs(np.asarray(finger_velocity, dtype=float)).max(axis=1) if len(t) else np.zeros(0)
    still = (dq < cfg.still_rad_s) & (dv < cfg.finger_still_mps)
    moving = dq > cfg.moving_factor * cfg.still_rad_s
    fingers_moving = dv > cfg.moving_factor * cfg.finger_still_mps
    cmds = list(gripper_commands)
    ci = 0
    state = bool(initial_open)
    out: list[HeuristicKeyframe] = []
    moved = changed = False
    changed_at = fingers_at = None  # when the gripper command last changed / the fingers started moving
    still_since = None
    for i in range(len(t)):
        while ci < len(cmds) and cmds[ci][0] <= t[i]:
            if bool(cmds[ci][1]) != state:
                state = bool(cmds[ci][1])
                changed, changed_at = True, float(cmds[ci][0])
            ci += 1
        if moving[i]:
            moved = True
        if fingers_moving[i] and fingers_at is None:
            fingers_at = float(t[i])
        if not still[i]:
            still_since = None
            continue
        still_since = t[i] if still_since is None else still_since
        if t[i] - still_since < cfg.hold_s:
            continue
        # the gripper acted right after the previous keyframe (the executor's arm-then-gripper order):
        # that keyframe is the same action; it now ends when the fingers have stopped
        near = lambda at: at is not None and out and at - out[-1].time_s <= cfg.merge_s  # noqa: E731
        if not moved and ((changed and near(changed_at)) or near(fingers_at)):
            out[-1] = HeuristicKeyframe(i, float(t[i]), state, "gripper")
        elif moved or changed:
            out.append(HeuristicKeyframe(i, float(t[i]), state, "stop" if moved else "gripper"))
        else:
            fingers_at = None
            continue
        moved = changed = False
        changed_at = fingers_at = None
    if len(t) and (moved or changed):
        out.append(HeuristicKeyframe(len(t) - 1, float(t[-1]), state, "last"))
    return out
