"""open_drawer: "open the <left|middle|right> drawer" of a three-drawer cabinet.

Variations (3): which drawer. Layout per seed: the cabinet at x in [0.64, 0.70] m, y in
[-0.06, 0.06] m, facing the robot base with a yaw offset in [-15, 15] deg; two distractor blocks
(5 cm, random colours) beside the robot, y in +-[0.18, 0.30] m, x in [0.25, 0.45] m, yaw in
[-45, 45] deg, clear of the space the open drawers sweep.
Success: the named drawer is out by >= SUCCESS_OPENING_M, the others stay closed (< CLOSED_M).
"""
from __future__ import annotations

import numpy as np
import pybullet as pb

from rvt_ros.sim.tasks import cabinet as cab
from rvt_ros.sim.tasks.base import Body, Keyframe, ObjectState, Task, TaskScene
from rvt_ros.sim.tasks.grasps import canonical_yaw, top_down_quaternion
from rvt_ros.sim.tasks.props import COLOR_NAMES, COLORS, box

SUCCESS_OPENING_M = 0.10
CLOSED_M = 0.03
#: Expert: how far it pulls, and the heights of approach/retreat above the handle, m.
PULL_M = 0.14
APPROACH_M = 0.10
CABINET_X = (0.64, 0.70)
CABINET_Y = (-0.06, 0.06)
CABINET_YAW_DEG = 15.0
BLOCK_M = 0.05
SIDE_X = (0.25, 0.45)
SIDE_Y_ABS = (0.18, 0.30)


def place_cabinet(client: int, rng: np.random.Generator) -> tuple[Body, float]:
    x, y = rng.uniform(*CABINET_X), rng.uniform(*CABINET_Y)
    yaw = cab.facing_yaw(x, y) + np.radians(rng.uniform(-CABINET_YAW_DEG, CABINET_YAW_DEG))
    return cab.build_cabinet(client, (x, y), yaw), yaw


def side_blocks(client: int, rng: np.random.Generator, cabinet: Body, colors, sides, size_m: float = BLOCK_M,
                name: str = "block") -> list[Body]:
    """Blocks beside the robot, one per side in `sides` (+1 left, -1 right), at x in SIDE_X, |y|
    in SIDE_Y_ABS, yaw in [-45, 45] deg, clear of the cabinet and of its open drawers."""
    cab_xy, cab_q = pb.getBasePositionAndOrientation(cabinet.body_id, physicsClientId=client)
    cab_yaw = pb.getEulerFromQuaternion(cab_q)[2]
    bodies = []
    h = size_m / 2
    for k, (c, side) in enumerate(zip(colors, sides)):
        for _ in range(1000):
            xy = np.array([rng.uniform(*SIDE_X), side * rng.uniform(*SIDE_Y_ABS)])
            if cab.clear_of_cabinet(xy, cab_xy[:2], cab_yaw, h * np.sqrt(2)):
                break
        else:
            raise RuntimeError("no room beside the cabinet")
        b = box(client, [h, h, h], [*xy, h], rng.uniform(-np.pi / 4, np.pi / 4), rgb=COLORS[c], mass_kg=0.1)
        bodies.append(Body(f"{name}{k}", "block", b, attrs={"color": c, "size_m": [size_m] * 3}))
    return bodies


def open_keyframes(state: ObjectState, k: int, pull_m: float = PULL_M) -> list[Keyframe]:
    """Approach above the fin handle, grasp it, pull along the drawer, let go, back off up."""
    h = cab.handle_position(state, k)
    _, yaw = cab.cabinet_pose(state)
    q = top_down_quaternion(canonical_yaw(yaw, np.pi))  # fingers close across the fin (cabinet y)
    out = h + pull_m * cab.pull_direction(state)
    up = np.array([0, 0, APPROACH_M])
    side = cab.DRAWERS[k]
    return [
        Keyframe(h + up, q, True, False, f"approach the {side} handle"),
        Keyframe(h, q, False, True, f"grasp the {side} handle"),
        Keyframe(out, q, False, True, f"pull the {side} drawer open"),
        Keyframe(out, q, True, True, "let go of the handle"),
        Keyframe(out + up, q, True, False, "retreat"),
    ]


class OpenDrawer(Task):
    name = "open_drawer"

    def num_variations(self) -> int:
        return len(cab.DRAWERS)

    def descriptions(self, variation: int) -> list[str]:
        self.check_variation(variation)
        s = cab.DRAWERS[variation]
        return [
            f"open the {s} drawer",
            f"grip the {s} handle and pull the {s} drawer open",
            f"slide the {s} drawer open",
            f"pull the {s} drawer out of the cabinet",
        ]

    def build(self, client: int, variation: int, rng: np.random.Generator) -> tuple[list[Body], dict]:
        cabinet, _ = place_cabinet(client, rng)
        colors = [COLOR_NAMES[i] for i in rng.choice(len(COLOR_NAMES), 2, replace=False)]
        bodies = [cabinet] + side_blocks(client, rng, cabinet, colors, (1, -1), name="distractor")
        return bodies, {"drawer": cab.DRAWERS[variation], "distractors": [b.name for b in bodies[1:]]}

    def success(self, scene: TaskScene, state: ObjectState) -> bool:
        k = cab.DRAWERS.index(scene.info["drawer"])
        others = [cab.drawer_opening(state, j) for j in range(3) if j != k]
        return cab.drawer_opening(state, k) >= SUCCESS_OPENING_M and max(others) < CLOSED_M

    def expert(self, scene: TaskScene, state: ObjectState) -> list[Keyframe]:
        return open_keyframes(state, cab.DRAWERS.index(scene.info["drawer"]))
