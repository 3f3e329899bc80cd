"""put_item_in_drawer: "put the item in the <left|middle|right> drawer" - open it, then place the
item (a 4 cm cube) inside.

Variations (3): which drawer. Layout per seed: the cabinet as in open_drawer; the item beside
the robot on the side away from the named drawer (either side for the middle one) and a
distractor block (5 cm) on the other side, both at x in open_drawer.SIDE_X, |y| in
open_drawer.SIDE_Y_ABS, clear of the space the open drawers sweep, yaw in [-45, 45] deg.
Success: the item's centre is inside the named drawer's box (per axis in the drawer's frame,
ITEM_MARGIN_M from the inner walls) and below its wall tops, wherever the drawer now stands.
"""
from __future__ import annotations

import numpy as np

from rvt_ros.sim.tasks import cabinet as cab
from rvt_ros.sim.tasks.base import Body, Keyframe, ObjectState, Task, TaskScene
from rvt_ros.sim.tasks.open_drawer import PULL_M, open_keyframes, place_cabinet, side_blocks
from rvt_ros.sim.tasks.place_in_tray import pick_and_place
from rvt_ros.sim.tasks.props import COLOR_NAMES, in_frame

ITEM_M = 0.04
ITEM_COLOR = "white"
ITEM_MARGIN_M = 0.005
RELEASE_ABOVE_M = 0.015


def drawer_frame_point(state: ObjectState, k: int, world_xyz) -> np.ndarray:
    """A world point -> drawer k's frame (its centre at floor level of the cabinet), m."""
    pos, yaw = cab.cabinet_pose(state)
    d = np.asarray(world_xyz, dtype=float) - pos
    c, s = np.cos(yaw), np.sin(yaw)
    local = np.array([c * d[0] + s * d[1], -s * d[0] + c * d[1], d[2]])
    return local - cab.drawer_local(k, cab.drawer_opening(state, k), (0.0, 0.0, 0.0))


class PutItemInDrawer(Task):
    name = "put_item_in_drawer"

    def num_variations(self) -> int:
        return len(cab.DRAWERS)

    def descriptions(self, variation: int) -> list[str]:
        self.check_variation(variation)
        s = cab.DRAWERS[variation]
        return [
            f"put the item in the {s} drawer",
            f"open the {s} drawer and place the block inside it",
            f"put the white cube away in the {s} drawer",
            f"store the item in the {s} drawer",
        ]

    def build(self, client: int, variation: int, rng: np.random.Generator) -> tuple[list[Body], dict]:
        cabinet, _ = place_cabinet(client, rng)
        side = {0: -1, 1: int(rng.choice([-1, 1])), 2: 1}[variation]  # the item away from the opening drawer
        others = [c for c in COLOR_NAMES if c != ITEM_COLOR]
        item = side_blocks(client, rng, cabinet, [ITEM_COLOR], (side,), size_m=ITEM_M, name="item")[0]
        item.name = "item"
        distractor = side_blocks(client, rng, cabinet, [others[rng.integers(len(others))]], (-side,), name="distractor")[0]
        return [cabinet, item, distractor], {"drawer": cab.DRAWERS[variation], "item": "item", "distractors": ["distractor"]}

    def success(self, scene: TaskScene, state: ObjectState) -> bool:
        k = cab.DRAWERS.index(scene.info["drawer"])
        p = drawer_frame_point(state, k, state.poses["item"][0])
        inner_x = cab.DRAWER_DEPTH_M / 2 - cab.WALL_M - ITEM_MARGIN_M
        inner_y = cab.DRAWER_WIDTH_M / 2 - cab.WALL_M - ITEM_MARGIN_M
        return bool(abs(p[0]) <= inner_x and abs(p[1]) <= inner_y and 0.0 < p[2] < cab.DRAWER_HEIGHT_M)

    def expert(self, scene: TaskScene, state: ObjectState) -> list[Keyframe]:
        """Open the drawer (open_drawer's 5 keyframes), then pick the item and lower it into the
        middle of the drawer's exposed part, fingers closing along the drawer's depth (its width
        leaves no room for open fingers across it)."""
        k = cab.DRAWERS.index(scene.info["drawer"])
        out = open_keyframes(state, k)
        pos, yaw = cab.cabinet_pose(state)
        # Exposed part of the drawer once open by PULL_M: from the cabinet front to the drawer's front wall.
        front_inner = cab.drawer_local(k, PULL_M, (-cab.DRAWER_DEPTH_M / 2 + cab.WALL_M, 0, 0))[0]
        x = (front_inner + (-cab.CABINET_DEPTH_M / 2)) / 2
        floor_z = 2 * cab.WALL_M
        place = in_frame(pos, yaw, (x, cab.drawer_y(k), floor_z + ITEM_M / 2 + RELEASE_ABOVE_M))
        ipos, iquat = state.poses["item"]
        return out + pick_and_place("item", ipos, iquat, place[:2], yaw + np.pi / 2, float(place[2]))
