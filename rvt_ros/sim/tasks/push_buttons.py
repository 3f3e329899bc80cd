"""push_buttons: "push the red button, then the blue button" - a sequence of coloured buttons.

Each button is a static housing with a plunger on a prismatic joint ("<button>/plunger", m
pressed in, 0 .. TRAVEL_M); a weak joint motor acts as friction so a pushed button stays in
(a latching push button). Variations (24): the colour sequence, of length 1 (6), 2 (10) or 3 (8),
drawn from BUTTON_COLORS in a fixed order; the scene always holds 3 buttons, the rest of them
distractors of other button colours. Layout per seed: the buttons at x in [0.40, 0.62] m, y in
[-0.20, 0.20] m, 4 cm apart at least, yaw in [-45, 45] deg.
Success (RLBench's): every button of the sequence is pressed (>= PRESSED_M), in the sequence's
order, and no other is. The order is info["pressed_order"], which on_physics_step keeps: the
buttons in the order they first went past PRESSED_M.
"""
from __future__ import annotations

from itertools import permutations

import numpy as np
import pybullet as pb

from rvt_ros.sim.tasks.base import Body, Keyframe, ObjectState, Task, TaskScene
from rvt_ros.sim.tasks.grasps import canonical_yaw, top_down_quaternion, yaw_of
from rvt_ros.sim.tasks.props import COLORS, Link, articulated, sample_positions

BUTTON_COLORS = ("red", "lime", "blue", "yellow", "cyan", "magenta")
SEQUENCES = (
    [(c,) for c in BUTTON_COLORS]
    + list(permutations(BUTTON_COLORS, 2))[::3]
    + list(permutations(BUTTON_COLORS, 3))[::15]
)
NUM_BUTTONS = 3
HOUSING_M = (0.07, 0.07, 0.02)
PLUNGER_M = (0.045, 0.045, 0.015)
TRAVEL_M = 0.012
PRESSED_M = 0.006
BUTTON_FRICTION_N = 3.0
#: Expert: the grasp point this far below the plunger's top presses it home; approach height.
PRESS_BELOW_TOP_M = 0.010
APPROACH_M = 0.08


def build_button(client: int, xy, yaw_rad: float, rgb) -> tuple[int, int]:
    hx, hy, hz = (v / 2 for v in HOUSING_M)
    px, py, pz = (v / 2 for v in PLUNGER_M)
    plunger = Link("plunger", [((px, py, pz), (0, 0, pz))], position=(0, 0, HOUSING_M[2]), joint=pb.JOINT_PRISMATIC,
                   axis=(0, 0, -1.0), mass_kg=0.02, rgb=rgb, limits=(0.0, TRAVEL_M), friction_n=BUTTON_FRICTION_N)
    body, joints = articulated(client, [((hx, hy, hz), (0, 0, hz))], [plunger], [xy[0], xy[1], 0.0], yaw_rad,
                               base_rgb=(0.2, 0.2, 0.2))
    return body, joints[0]


def plunger_top(state: ObjectState, name: str) -> np.ndarray:
    pos = np.asarray(state.poses[name][0], dtype=float)
    return pos + np.array([0, 0, HOUSING_M[2] + PLUNGER_M[2] - state.joints[f"{name}/plunger"]])


class PushButtons(Task):
    name = "push_buttons"

    def num_variations(self) -> int:
        return len(SEQUENCES)

    def descriptions(self, variation: int) -> list[str]:
        self.check_variation(variation)
        seq = SEQUENCES[variation]
        if len(seq) == 1:
            c = seq[0]
            return [f"push the {c} button", f"press the {c} button", f"push down the {c} button"]
        chain = ", then the ".join(f"{c} button" for c in seq)
        names = ", ".join(seq[:-1]) + f" and {seq[-1]}"
        return [
            f"push the {chain}",
            f"press the {chain}",
            f"push the {names} buttons in that order",
            f"press the buttons in the order {', '.join(seq)}",
        ]

    def build(self, client: int, variation: int, rng: np.random.Generator) -> tuple[list[Body], dict]:
        seq = SEQUENCES[variation]
        others = [c for c in BUTTON_COLORS if c not in seq]
        colors = list(seq) + [others[i] for i in rng.choice(len(others), NUM_BUTTONS - len(seq), replace=False)]
        order = rng.permutation(NUM_BUTTONS)  # which button stands where: the sequence is not the layout
        xy = sample_positions(rng, [HOUSING_M[0] / np.sqrt(2)] * NUM_BUTTONS, clearance_m=0.04,
                              area_x=(0.40, 0.62), area_y=(-0.20, 0.20))
        bodies = []
        for k in range(NUM_BUTTONS):
            c = colors[order[k]]
            body, j = build_button(client, xy[k], rng.uniform(-np.pi / 4, np.pi / 4), COLORS[c])
            bodies.append(Body(f"button{k}", "button", body, (f"button{k}/plunger",), (j,),
                               attrs={"color": c, "size_m": list(HOUSING_M)}))
        by_color = {b.attrs["color"]: b.name for b in bodies}
        return bodies, {"sequence": list(seq), "targets": [by_color[c] for c in seq],
                        "distractors": [b.name for b in bodies if b.attrs["color"] not in seq], "pressed_order": []}

    def on_physics_step(self, client: int, scene: TaskScene) -> None:
        order = scene.info["pressed_order"]
        if len(order) == len(scene.bodies):
            return
        for b in scene.bodies:
            if b.name not in order and pb.getJointState(b.body_id, b.joint_indices[0], physicsClientId=client)[0] >= PRESSED_M:
                order.append(b.name)

    def success(self, scene: TaskScene, state: ObjectState) -> bool:
        pressed = {b.name for b in scene.bodies if state.joints[f"{b.name}/plunger"] >= PRESSED_M}
        return pressed == set(scene.info["targets"]) and scene.info["pressed_order"] == scene.info["targets"]

    def expert(self, scene: TaskScene, state: ObjectState) -> list[Keyframe]:
        """Per button of the sequence: above it with closed fingers, press straight down, back up."""
        out = []
        for name in scene.info["targets"]:
            top = plunger_top(state, name)
            q = top_down_quaternion(canonical_yaw(yaw_of(state.poses[name][1])))
            press = top - np.array([0, 0, PRESS_BELOW_TOP_M])
            above = top + np.array([0, 0, APPROACH_M])
            out += [
                Keyframe(above, q, False, False, f"above {name}"),
                Keyframe(press, q, False, True, f"press {name}"),
                Keyframe(above, q, False, True, f"back up from {name}"),
            ]
        return out
