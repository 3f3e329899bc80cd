"""place_in_tray: "put the <colour> block in the tray".

Variations (12): the colour of the block to move (BLOCK_COLORS). The scene: a static open tray
(TRAY_INNER_M inside, walls TRAY_WALL_H_M high), the target block and two distractor blocks of
other colours (5 cm). Layout per seed: all four props sampled in the prop area (props.AREA_X/Y)
with 4 cm between footprints; block yaw in [-45, 45] deg, tray yaw in [-45, 45] deg.
Success: the target block's centre is inside the tray's inner square (per axis, in the tray's
frame, minus half a block) and below the wall tops; no distractor is in the tray.
"""
from __future__ import annotations

import numpy as np

from rvt_ros.sim.tasks.base import Body, Keyframe, ObjectState, Task, TaskScene
from rvt_ros.sim.tasks.grasps import canonical_yaw, top_down_quaternion, yaw_of
from rvt_ros.sim.tasks.props import COLORS, articulated, box, sample_positions

BLOCK_COLORS = ("red", "lime", "blue", "yellow", "cyan", "magenta", "orange", "purple", "teal", "white", "navy", "olive")
BLOCK_M = 0.05
TRAY_INNER_M = 0.15
TRAY_WALL_M = 0.01
TRAY_WALL_H_M = 0.04
TRAY_FLOOR_M = 0.01
APPROACH_M = 0.10
CARRY_Z_M = 0.25
RELEASE_ABOVE_M = 0.015


def build_tray(client: int, xy, yaw_rad: float, rgb=(0.3, 0.3, 0.35)) -> int:
    """An open box: a floor and four walls, static."""
    i, t, h, f = TRAY_INNER_M / 2, TRAY_WALL_M / 2, TRAY_WALL_H_M / 2, TRAY_FLOOR_M / 2
    o = i + t
    parts = [
        ((o + t, o + t, f), (0, 0, f)),
        ((t, o + t, h), (o, 0, h)), ((t, o + t, h), (-o, 0, h)),
        ((i, t, h), (0, o, h)), ((i, t, h), (0, -o, h)),
    ]
    body, _ = articulated(client, parts, [], [xy[0], xy[1], 0.0], yaw_rad, base_rgb=rgb)
    return body


def in_tray(state: ObjectState, name: str, tray: str = "tray") -> bool:
    p = np.asarray(state.poses[name][0])
    tp, tq = state.poses[tray]
    yaw = yaw_of(tq)
    d = p[:2] - np.asarray(tp[:2])
    c, s = np.cos(yaw), np.sin(yaw)
    local = np.array([c * d[0] + s * d[1], -s * d[0] + c * d[1]])
    return bool(np.all(np.abs(local) <= TRAY_INNER_M / 2 - BLOCK_M / 4) and p[2] < TRAY_WALL_H_M + BLOCK_M / 2)


def pick_and_place(name: str, pos, quat, place_xy, place_yaw: float, release_z: float) -> list[Keyframe]:
    """Approach, grasp, lift, carry, lower, release, retreat: the top-down pick-and-place of a block."""
    g = top_down_quaternion(canonical_yaw(yaw_of(quat)))
    p = top_down_quaternion(canonical_yaw(place_yaw))
    x, y, z = (float(v) for v in pos)
    px, py = (float(v) for v in place_xy)
    return [
        Keyframe(np.array([x, y, z + APPROACH_M]), g, True, False, f"approach {name}"),
        Keyframe(np.array([x, y, z]), g, False, True, f"grasp {name}"),
        Keyframe(np.array([x, y, CARRY_Z_M]), g, False, False, f"lift {name}"),
        Keyframe(np.array([px, py, CARRY_Z_M]), p, False, False, f"carry {name}"),
        Keyframe(np.array([px, py, release_z]), p, True, True, f"place {name}"),
        Keyframe(np.array([px, py, CARRY_Z_M]), p, True, False, "retreat"),
    ]


class PlaceInTray(Task):
    name = "place_in_tray"

    def num_variations(self) -> int:
        return len(BLOCK_COLORS)

    def descriptions(self, variation: int) -> list[str]:
        self.check_variation(variation)
        c = BLOCK_COLORS[variation]
        return [
            f"put the {c} block in the tray",
            f"place the {c} cube into the tray",
            f"pick up the {c} block and drop it in the tray",
            f"move the {c} block into the grey tray",
        ]

    def build(self, client: int, variation: int, rng: np.random.Generator) -> tuple[list[Body], dict]:
        color = BLOCK_COLORS[variation]
        others = [c for c in BLOCK_COLORS if c != color]
        colors = [color] + [others[i] for i in rng.choice(len(others), 2, replace=False)]
        tray_r = (TRAY_INNER_M / 2 + TRAY_WALL_M) * np.sqrt(2)
        xy = sample_positions(rng, [tray_r] + [BLOCK_M / np.sqrt(2)] * 3, clearance_m=0.04)
        yaws = rng.uniform(-np.pi / 4, np.pi / 4, size=4)
        size = TRAY_INNER_M + 2 * TRAY_WALL_M
        bodies = [Body("tray", "tray", build_tray(client, xy[0], yaws[0]), attrs={"size_m": [size, size, TRAY_WALL_H_M]})]
        h = BLOCK_M / 2
        for k, c in enumerate(colors):
            b = box(client, [h, h, h], [*xy[k + 1], h], yaws[k + 1], rgb=COLORS[c], mass_kg=0.1)
            bodies.append(Body(f"block{k}", "block", b, attrs={"color": c, "size_m": [BLOCK_M] * 3}))
        return bodies, {"color": color, "target": "block0", "distractors": ["block1", "block2"]}

    def success(self, scene: TaskScene, state: ObjectState) -> bool:
        return in_tray(state, scene.info["target"]) and not any(in_tray(state, d) for d in scene.info["distractors"])

    def expert(self, scene: TaskScene, state: ObjectState) -> list[Keyframe]:
        name = scene.info["target"]
        pos, quat = state.poses[name]
        tp, tq = state.poses["tray"]
        return pick_and_place(name, pos, quat, tp[:2], yaw_of(tq), TRAY_FLOOR_M + BLOCK_M / 2 + RELEASE_ABOVE_M)
