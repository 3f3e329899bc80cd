"""turn_tap: "turn the <left|right> tap <anticlockwise|clockwise>" - a lever on a revolute joint.

The tap is one static multibody: a low base plate with two posts (left = its +y, right = -y),
each topped by a lever bar on a revolute joint about z ("tap/<side>", rad, 0 = the bar along
the base's x, anticlockwise positive seen from above); a weak joint motor acts as friction so a
turned lever stays. Variations (4): tap side x direction. Layout per seed: the base at x in
[0.48, 0.58] m, y in [-0.10, 0.10] m, yaw in [-29, 29] deg (so a 60 deg turn either way keeps the wrist
in its canonical yaw range); one distractor block (5 cm) in the
prop area, 6 cm clear of the tap.
Success: the named lever turned by >= SUCCESS_DEG in the commanded direction, the other by
less than IDLE_DEG either way.
"""
from __future__ import annotations

import numpy as np
import pybullet as pb

from rvt_ros.sim.tasks.base import Body, Keyframe, ObjectState, Task, TaskScene
from rvt_ros.sim.tasks.grasps import top_down_quaternion, yaw_of
from rvt_ros.sim.tasks.props import COLOR_NAMES, COLORS, Link, articulated, box, in_frame, sample_positions

SIDES = ("left", "right")
DIRECTIONS = ("anticlockwise", "clockwise")
TAP_SPACING_M = 0.16
BASE_M = (0.10, 0.26, 0.02)
POST_M = (0.012, 0.012, 0.08)
LEVER_M = (0.09, 0.016, 0.03)
TURN_DEG = 60.0
SUCCESS_DEG = 45.0
#: Base (and so resting lever) yaw range, deg: with TURN_DEG, the wrist stays in its canonical yaw range.
BASE_YAW_DEG = 29.0
IDLE_DEG = 20.0
TAP_FRICTION_NM = 0.3
#: N m s/rad. pybullet applies it explicitly: damping * dt must stay well below the lever's inertia
#: about its axis (3.5e-5 kg m^2), or it feeds motion (0.2 made a released lever spin at 64 rad/s).
TAP_DAMPING_NMS = 0.002
#: Expert: the grasp point this far above the lever's centre; approach height above its top.
GRASP_ABOVE_CENTRE_M = 0.004
APPROACH_M = 0.08


def tap_y(side: str) -> float:
    return TAP_SPACING_M / 2 if side == "left" else -TAP_SPACING_M / 2


def build_tap(client: int, xy, yaw_rad: float) -> tuple[int, list[int]]:
    bx, by, bz = (v / 2 for v in BASE_M)
    px, py, pz = (v / 2 for v in POST_M)
    lx, ly, lz = (v / 2 for v in LEVER_M)
    base = [((bx, by, bz), (0, 0, bz))]
    base += [((px, py, pz), (0, tap_y(s), BASE_M[2] + pz)) for s in SIDES]
    links = [
        Link(s, [((lx, ly, lz), (0, 0, lz)), ((ly, ly, lz * 0.6), (lx - ly, 0, lz))], position=(0, tap_y(s), BASE_M[2] + POST_M[2]),
             joint=pb.JOINT_REVOLUTE, axis=(0, 0, 1.0), mass_kg=0.05, rgb=(0.75, 0.75, 0.8) if s == "left" else (0.6, 0.6, 0.7),
             limits=(-2.5, 2.5), friction_n=TAP_FRICTION_NM, damping=TAP_DAMPING_NMS)
        for s in SIDES
    ]
    return articulated(client, base, links, [xy[0], xy[1], 0.0], yaw_rad, base_rgb=(0.35, 0.35, 0.4))


def lever_centre(state: ObjectState, side: str) -> np.ndarray:
    pos, quat = state.poses["tap"]
    return in_frame(np.asarray(pos), yaw_of(quat), (0, tap_y(side), BASE_M[2] + POST_M[2] + LEVER_M[2] / 2))


def grasp_yaws(lever_yaw: float, turn_rad: float) -> tuple[float, float]:
    """Start and end tool yaws for turning a lever (symmetric under 180 deg) by turn_rad: the
    start is the lever's yaw in [-90, 90) deg, the canonical range of a parallel gripper's yaw.
    The end is canonical too as long as |lever yaw| + |turn| < 90 deg, which the layout keeps
    (BASE_YAW_DEG + TURN_DEG < 90): a flipped end pose would turn the lever the other way."""
    a = (lever_yaw + np.pi / 2) % np.pi - np.pi / 2
    return float(a), float(a + turn_rad)


class TurnTap(Task):
    name = "turn_tap"

    def _choice(self, variation: int) -> tuple[str, str]:
        self.check_variation(variation)
        return SIDES[variation // 2], DIRECTIONS[variation % 2]

    def num_variations(self) -> int:
        return len(SIDES) * len(DIRECTIONS)

    def descriptions(self, variation: int) -> list[str]:
        side, d = self._choice(variation)
        verb = "open" if d == "anticlockwise" else "close"
        return [
            f"turn the {side} tap {d}",
            f"rotate the {side} tap's handle {d}",
            f"grasp the {side} tap and turn it {d}",
            f"{verb} the {side} tap by turning it {d}",
        ]

    def build(self, client: int, variation: int, rng: np.random.Generator) -> tuple[list[Body], dict]:
        side, d = self._choice(variation)
        tap_r = np.hypot(BASE_M[0], BASE_M[1]) / 2 + LEVER_M[0] / 2
        xy = None
        for _ in range(1000):
            tap_xy = np.array([rng.uniform(0.48, 0.58), rng.uniform(-0.10, 0.10)])
            try:
                xy = sample_positions(rng, [0.05 / np.sqrt(2)], 0.0)[0]
            except RuntimeError:
                continue
            if np.linalg.norm(xy - tap_xy) > tap_r + 0.05 / np.sqrt(2) + 0.06:
                break
        else:
            raise RuntimeError("turn_tap: no room for the distractor")
        body, joints = build_tap(client, tap_xy, np.radians(rng.uniform(-BASE_YAW_DEG, BASE_YAW_DEG)))
        c = COLOR_NAMES[rng.integers(len(COLOR_NAMES))]
        block = box(client, [0.025] * 3, [*xy, 0.025], rng.uniform(-np.pi / 4, np.pi / 4), rgb=COLORS[c], mass_kg=0.1)
        return [
            Body("tap", "tap", body, tuple(f"tap/{s}" for s in SIDES), tuple(joints), attrs={"size_m": list(BASE_M)}),
            Body("distractor", "block", block, attrs={"color": c, "size_m": [0.05] * 3}),
        ], {"side": side, "direction": d, "distractors": ["distractor"]}

    def success(self, scene: TaskScene, state: ObjectState) -> bool:
        side, sign = scene.info["side"], (1.0 if scene.info["direction"] == "anticlockwise" else -1.0)
        other = [s for s in SIDES if s != side][0]
        turned = np.degrees(sign * state.joints[f"tap/{side}"])
        return bool(turned >= SUCCESS_DEG and abs(np.degrees(state.joints[f"tap/{other}"])) < IDLE_DEG)

    def expert(self, scene: TaskScene, state: ObjectState) -> list[Keyframe]:
        """Above the lever's pivot, grasp it across its bar, turn the wrist TURN_DEG, let go, up."""
        side = scene.info["side"]
        sign = 1.0 if scene.info["direction"] == "anticlockwise" else -1.0
        lever_yaw = yaw_of(state.poses["tap"][1]) + state.joints[f"tap/{side}"]
        a, b = grasp_yaws(lever_yaw, sign * np.radians(TURN_DEG))
        c = lever_centre(state, side) + np.array([0, 0, GRASP_ABOVE_CENTRE_M])
        up = np.array([0, 0, APPROACH_M])
        qa, qb = top_down_quaternion(a), top_down_quaternion(b)
        return [
            Keyframe(c + up, qa, True, False, f"above the {side} tap"),
            Keyframe(c, qa, False, True, f"grasp the {side} lever"),
            Keyframe(c, qb, False, True, f"turn it {scene.info['direction']}"),
            Keyframe(c, qb, True, True, "let go"),
            Keyframe(c + up, qb, True, False, "retreat"),
        ]
