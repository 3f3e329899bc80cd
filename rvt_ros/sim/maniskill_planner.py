"""ManiSkill's own motion-planning solutions (mani_skill.examples.motionplanning.panda) as one
continuous joint motion: what a person teleoperating would have commanded, with no keyframes.

    motion = planned_motion("stack_cube", seed=3)     # runs the planner in a physics-only copy
    motion.times_s (T,), motion.arm (T, 7) rad, motion.fingers (T,) m, motion.planner_success
    arm, hand = motion.trajectories()                 # JointTrajectoryController.submit() arguments

`python -m rvt_ros.sim.maniskill_planner --task T --seed S --out motion.npz` writes one for a
process without ManiSkill (the tests, a recorder). The planner commands the gripper as ManiSkill's
action -1 (closed) / 1 (open) within 6 control steps; a Panda hand moves at FINGER_SPEED_MPS, so
the arm holds still while the fingers travel (as a teleoperator waits for the gripper), and it
pauses at each of the planner's waypoints (WAYPOINT_PAUSE_S). The copy the planner runs in plays
its actions the same way (_Recorder), so that a plan made from the copy's state (PegInsertionSide's
insertion, from the peg as grasped) holds in the world that replays it.
"""
from __future__ import annotations

import argparse
from dataclasses import dataclass

import numpy as np

from rvt_ros.core import franka
from rvt_ros.sim.maniskill import CONTROL_HZ, TASKS, finger_opening, gripper_action, make_env

#: ManiSkill's solve() per task (mani_skill.examples.motionplanning.panda.solutions).
SOLUTIONS = {
    "pick_cube": "solvePickCube", "stack_cube": "solveStackCube", "push_cube": "solvePushCube",
    "pull_cube": "solvePullCube", "lift_peg_upright": "solveLiftPegUpright", "peg_insertion_side": "solvePegInsertionSide",
}
GRIP_MARGIN_S = 0.2  # the arm waits this long after the fingers arrive
#: A person stops at each waypoint before going on: the hold before a motion that starts from rest
#: (the planner's paths start and end at rest) and before a gripper change. It is what makes the
#: waypoints keyframes for the heuristic (rvt_ros.data.keyframes: still for hold_s).
WAYPOINT_PAUSE_S = 0.5
REST_RAD = 1e-4  # a control step whose set point moves less than this (every joint) is at rest
WAYPOINT_SAME_RAD = 0.02  # holds this close (every joint; about a centimetre at the hand) are one waypoint
OPEN_ABOVE_M = 0.5 * (franka.FINGER_MIN_M + franka.FINGER_MAX_M)  # a finger opening above this is an open gripper
#: A step of the planner's set point may be faster than the Panda's joint speed limits (where one of
#: its paths starts from where the arm lagged, not from the last set point); it then takes as many
#: control steps as it needs at this fraction of the limits, or our controllers would refuse it.
SPEED_FRACTION = 0.9


@dataclass
class PlannedMotion:
    """times_s (T,) from 0; arm (T, 7) rad; fingers (T,) m, each finger's opening; planner_success:
    the task's verdict at the planner's last step in its own copy of the scene."""

    task: str
    seed: int
    times_s: np.ndarray
    arm: np.ndarray
    fingers: np.ndarray
    planner_success: bool

    def trajectories(self, start_s: float | None = None) -> tuple[dict, dict]:
        """(arm, hand) keyword arguments for JointTrajectoryController.submit(): positions only
        (linear interpolation), starting at `start_s` (None: on receipt)."""
        times = list(self.times_s[1:] - self.times_s[0] + 1.0 / CONTROL_HZ)
        arm = {"joint_names": list(franka.ARM_JOINTS), "times_s": times, "positions": list(self.arm[1:]), "start_s": start_s}
        hand = {"joint_names": list(franka.FINGER_JOINTS), "times_s": times,
                "positions": [np.array([f, f]) for f in self.fingers[1:]], "start_s": start_s}
        return arm, hand

    def waypoints(self) -> list[tuple[np.ndarray, bool]]:
        """Where the motion holds still (a waypoint, a gripper change) and its end: [(arm q (7,)
        rad, gripper open after it)], in order; what a keyframe replay of this motion plays."""
        dt = 1.0 / CONTROL_HZ
        out = []
        for k in range(1, len(self.times_s)):
            held = self.times_s[k] - self.times_s[k - 1] > dt + 1e-9 and np.array_equal(self.arm[k], self.arm[k - 1])
            if held:  # a hold (not a step slowed to the speed limits): the pause before it ended a motion
                q, is_open = self.arm[k - 1], bool(self.fingers[k] > OPEN_ABOVE_M)
                if out and np.allclose(out[-1][0], q, atol=WAYPOINT_SAME_RAD):
                    out[-1] = (q, is_open)  # holds at one pose (a pause, a gripper change): one waypoint
                else:
                    out.append((q, is_open))
        end = (self.arm[-1], bool(self.fingers[-1] > OPEN_ABOVE_M))
        if out and np.allclose(out[-1][0], end[0], atol=WAYPOINT_SAME_RAD):
            out[-1] = end
        else:
            out.append(end)
        return out[1:] if out and np.allclose(out[0][0], self.arm[0], atol=WAYPOINT_SAME_RAD) else out  # not the start pose

    def save(self, path) -> None:
        np.savez(path, task=self.task, seed=self.seed, times_s=self.times_s, arm=self.arm, fingers=self.fingers,
                 planner_success=self.planner_success)

    @classmethod
    def load(cls, path) -> "PlannedMotion":
        d = np.load(path)
        return cls(str(d["task"]), int(d["seed"]), d["times_s"], d["arm"], d["fingers"], bool(d["planner_success"]))


def _grip_steps(change_m: float) -> int:
    """Control steps the arm holds while the fingers travel change_m (at FINGER_SPEED_MPS, plus GRIP_MARGIN_S)."""
    return max(1, round((change_m / franka.FINGER_SPEED_MPS + GRIP_MARGIN_S) * CONTROL_HZ))


def _slowed_steps(step_rad: np.ndarray) -> int:
    """Control steps a set-point step (7,) rad takes at SPEED_FRACTION of the Panda's joint speed limits (at least 1)."""
    return max(1, int(np.ceil(float(np.max(np.abs(step_rad) / (SPEED_FRACTION * franka.DQ_MAX))) * CONTROL_HZ - 1e-9)))


class _Recorder:
    """Stands in for the gym environment the solutions step: records every action they send, after
    the robot's state at reset as action 0 (a solution's first action can change the gripper).

    The copy plays each action as the world will replay it (_retime): before a gripper change the
    arm pauses and holds while the fingers travel, and a step too fast for the Panda is slowed, so
    what the solution plans later (the peg's insertion, from the peg as grasped) starts from the
    state the world will be in. Only the pauses before motions from rest, with everything still,
    are left out here (whether a motion is one the pause is for is known only after it)."""

    def __init__(self, env, pause_s: float):
        self.env, self.unwrapped, self.actions = env, env, []
        self.pause_steps = round(pause_s * CONTROL_HZ)
        self.info = {}

    def reset(self, **kwargs):
        out = self.env.reset(**kwargs)
        q = self.env.agent.robot.get_qpos()[0].cpu().numpy()
        self.actions = [np.concatenate([q[:7], [gripper_action(q[7])]])]
        return out

    def step(self, action):
        action = np.asarray(action, dtype=float).copy()
        last = self.actions[-1]
        before, after = finger_opening(last[7]), finger_opening(action[7])
        if abs(after - before) > 1e-6:
            for _ in range(self.pause_steps):
                self.env.step(last.astype(np.float32))
            n = _grip_steps(abs(after - before))
            for i in range(1, n + 1):  # the fingers' set point moves linearly, as our hand controller's
                self.env.step(np.concatenate([last[:7], [gripper_action(before + (after - before) * i / n)]]).astype(np.float32))
        n = _slowed_steps(action[:7] - last[:7])
        for i in range(1, n):
            self.env.step(np.concatenate([last[:7] + (action[:7] - last[:7]) * i / n, action[7:]]).astype(np.float32))
        self.actions.append(action)
        out = self.env.step(action.astype(np.float32))
        self.info = out[4]
        return out

    def __getattr__(self, name):
        return getattr(self.env, name)


def _motion_ahead(actions: np.ndarray, k: int) -> float:
    """How far (the largest joint, rad) the arm's set point goes from step k - 1 until it rests again."""
    start, j = actions[k - 1, :7], k
    while j < len(actions) and float(np.abs(actions[j, :7] - actions[j - 1, :7]).max()) >= REST_RAD:
        j += 1
    return float(np.abs(actions[j - 1, :7] - start).max())


def _retime(actions: np.ndarray, pause_s: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Planner actions (T, 8) at CONTROL_HZ -> times, arm (T', 7), fingers (T',): the arm holds for
    pause_s before each gripper change and before each motion from rest that goes further than
    WAYPOINT_SAME_RAD (a person stops at each waypoint, not before each small correction), and while
    the fingers travel at FINGER_SPEED_MPS; a step too fast for the Panda is slowed (SPEED_FRACTION)."""
    dt = 1.0 / CONTROL_HZ
    fingers = finger_opening(actions[:, 7])
    times, arm, opening = [0.0], [actions[0, :7]], [fingers[0]]
    resting = True

    def hold(duration: float) -> None:
        times.append(times[-1] + duration)
        arm.append(arm[-1])
        opening.append(opening[-1])

    for k in range(1, len(actions)):
        change = abs(fingers[k] - opening[-1])
        moving = float(np.abs(actions[k, :7] - actions[k - 1, :7]).max()) >= REST_RAD
        if change > 1e-6 or (moving and resting and _motion_ahead(actions, k) > WAYPOINT_SAME_RAD):
            hold(pause_s)
        if change > 1e-6:  # the fingers travel; the arm holds where it is
            hold(_grip_steps(change) * dt)
            opening[-1] = fingers[k]
        resting = not moving
        times.append(times[-1] + dt * _slowed_steps(actions[k, :7] - arm[-1]))
        arm.append(actions[k, :7])
        opening.append(fingers[k])
    return np.array(times), np.array(arm), np.array(opening)


def planned_motion(task: str, seed: int, pause_s: float = WAYPOINT_PAUSE_S) -> PlannedMotion:
    """Run ManiSkill's solution for (task, seed) in a physics-only copy of the world's scene."""
    from mani_skill.examples.motionplanning.panda import solutions  # lazy: the ManiSkill environment only

    spec = TASKS[task]
    env = make_env(spec, [], "none", "none")
    try:
        recorder = _Recorder(env, pause_s)
        result = getattr(solutions, SOLUTIONS[task])(recorder, seed=int(seed))
        success = result != -1 and bool(recorder.info.get("success", [False])[0])
    finally:
        env.close()
    times, arm, fingers = _retime(np.array(recorder.actions), pause_s)
    return PlannedMotion(task, int(seed), times, arm, fingers, success)


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description="ManiSkill's planner solution for one scene, as a joint motion (.npz)")
    parser.add_argument("--task", required=True, choices=list(TASKS))
    parser.add_argument("--seed", type=int, required=True)
    parser.add_argument("--out", required=True, help="the .npz to write")
    args = parser.parse_args(argv)
    motion = planned_motion(args.task, args.seed)
    motion.save(args.out)
    print(f"{args.task} seed {args.seed}: {len(motion.times_s)} points, {motion.times_s[-1]:.2f} s, planner success {motion.planner_success}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
