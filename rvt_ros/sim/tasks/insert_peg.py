"""insert_peg: "put the peg in the <colour> hole" - a precision insertion.

The peg is a cylinder (PEG_DIAMETER_M across, PEG_HEIGHT_M tall); each hole block is a static
square frame whose hole is HOLE_M across: 8 mm more than the peg (a 4 mm gap each side when
centred, under the 1 cm clearance bound), with a 5 mm x 45 deg chamfer around the hole's mouth
(a stepped ring of thin boxes). Variations (6): the colour of the target hole (HOLE_COLORS); two
more hole blocks of other colours are distractors. Layout per seed: the peg and the three hole
blocks sampled in the prop area (props.AREA_X/Y) 5 cm apart at least, hole yaw in [-45, 45] deg.
Success: the peg's bottom is at least SUCCESS_DEPTH_M below the target hole's top and its
axis within SUCCESS_XY_M of the hole's centre.
"""
from __future__ import annotations

import numpy as np
import pybullet as pb

from rvt_ros.sim.tasks.base import Body, Keyframe, ObjectState, Task, TaskScene
from rvt_ros.sim.tasks.grasps import top_down_quaternion
from rvt_ros.sim.tasks.props import COLORS, articulated, sample_positions

HOLE_COLORS = ("red", "lime", "blue", "yellow", "cyan", "magenta")
PEG_DIAMETER_M = 0.030
PEG_HEIGHT_M = 0.10
HOLE_M = 0.038
BLOCK_OUTER_M = 0.10
BLOCK_HEIGHT_M = 0.05
CHAMFER_M = 0.005
SUCCESS_DEPTH_M = 0.02
SUCCESS_XY_M = 0.006
#: Expert: grasp this far below the peg's top; hover with the peg's bottom this far above the
#: hole; push it this deep into the hole before letting go; carry height.
GRASP_BELOW_TOP_M = 0.02
HOVER_M = 0.02
INSERT_DEPTH_M = 0.035
CARRY_Z_M = 0.25
APPROACH_M = 0.08


def build_hole_block(client: int, xy, yaw_rad: float, rgb) -> int:
    """A square frame around a HOLE_M hole through to the table, chamfered at the mouth."""
    o, i, h = BLOCK_OUTER_M / 2, HOLE_M / 2, BLOCK_HEIGHT_M
    w = (o - i) / 2  # half the wall width
    body_h = h - CHAMFER_M
    parts = []

    def ring(inner, z0, z1):
        ww = (o - inner) / 2
        hz = (z1 - z0) / 2
        zc = (z0 + z1) / 2
        return [
            ((ww, o, hz), (inner + ww, 0, zc)), ((ww, o, hz), (-inner - ww, 0, zc)),
            ((inner, ww, hz), (0, inner + ww, zc)), ((inner, ww, hz), (0, -inner - ww, zc)),
        ]

    parts += ring(i, 0.0, body_h)
    steps = 3  # the chamfer as a stair: each step wider by CHAMFER_M / steps
    for k in range(steps):
        z0 = body_h + k * CHAMFER_M / steps
        parts += ring(i + (k + 1) * CHAMFER_M / steps, z0, z0 + CHAMFER_M / steps)
    assert w > CHAMFER_M
    body, _ = articulated(client, parts, [], [xy[0], xy[1], 0.0], yaw_rad, base_rgb=rgb)
    pb.changeDynamics(body, -1, lateralFriction=0.3, physicsClientId=client)
    return body


def build_peg(client: int, xy, rgb=(0.9, 0.9, 0.9)) -> int:
    r, h = PEG_DIAMETER_M / 2, PEG_HEIGHT_M
    col = pb.createCollisionShape(pb.GEOM_CYLINDER, radius=r, height=h, physicsClientId=client)
    vis = pb.createVisualShape(pb.GEOM_CYLINDER, radius=r, length=h, rgbaColor=[*rgb, 1.0], physicsClientId=client)
    body = pb.createMultiBody(0.05, col, vis, basePosition=[xy[0], xy[1], h / 2], physicsClientId=client)
    pb.changeDynamics(body, -1, lateralFriction=1.0, spinningFriction=0.001, rollingFriction=0.0, physicsClientId=client)
    return body


class InsertPeg(Task):
    name = "insert_peg"

    def num_variations(self) -> int:
        return len(HOLE_COLORS)

    def descriptions(self, variation: int) -> list[str]:
        self.check_variation(variation)
        c = HOLE_COLORS[variation]
        return [
            f"put the peg in the {c} hole",
            f"insert the peg into the {c} block's hole",
            f"pick up the peg and insert it in the {c} hole",
            f"fit the white peg into the {c} square hole",
        ]

    def build(self, client: int, variation: int, rng: np.random.Generator) -> tuple[list[Body], dict]:
        color = HOLE_COLORS[variation]
        others = [c for c in HOLE_COLORS if c != color]
        colors = [color] + [others[i] for i in rng.choice(len(others), 2, replace=False)]
        xy = sample_positions(rng, [PEG_DIAMETER_M / 2] + [BLOCK_OUTER_M / np.sqrt(2)] * 3, clearance_m=0.05)
        bodies = [Body("peg", "peg", build_peg(client, xy[0]), attrs={"color": "white", "size_m": [PEG_DIAMETER_M, PEG_DIAMETER_M, PEG_HEIGHT_M]})]
        for k, c in enumerate(colors):
            b = build_hole_block(client, xy[k + 1], rng.uniform(-np.pi / 4, np.pi / 4), COLORS[c])
            bodies.append(Body(f"hole{k}", "hole_block", b, attrs={"color": c, "size_m": [BLOCK_OUTER_M, BLOCK_OUTER_M, BLOCK_HEIGHT_M], "hole_m": HOLE_M}))
        return bodies, {"color": color, "target": "hole0", "distractors": ["hole1", "hole2"]}

    def success(self, scene: TaskScene, state: ObjectState) -> bool:
        peg = np.asarray(state.poses["peg"][0])
        hole = np.asarray(state.poses[scene.info["target"]][0])
        bottom = peg[2] - PEG_HEIGHT_M / 2
        return bool(bottom <= BLOCK_HEIGHT_M - SUCCESS_DEPTH_M and np.linalg.norm(peg[:2] - hole[:2]) <= SUCCESS_XY_M)

    def expert(self, scene: TaskScene, state: ObjectState) -> list[Keyframe]:
        """Grasp the peg near its top, lift, carry over the hole, lower until its bottom hovers
        just above the hole, push it in, let go, retreat. The peg is round: any yaw grasps it."""
        peg = np.asarray(state.poses["peg"][0])
        hole = np.asarray(state.poses[scene.info["target"]][0])
        q = top_down_quaternion(0.0)
        grip = peg[2] + PEG_HEIGHT_M / 2 - GRASP_BELOW_TOP_M  # grasp point height
        below = grip - (peg[2] - PEG_HEIGHT_M / 2)  # grasp point above the peg's bottom
        hx, hy = float(hole[0]), float(hole[1])
        px, py = float(peg[0]), float(peg[1])
        return [
            Keyframe(np.array([px, py, grip + APPROACH_M]), q, True, False, "approach the peg"),
            Keyframe(np.array([px, py, grip]), q, False, True, "grasp the peg"),
            Keyframe(np.array([px, py, CARRY_Z_M]), q, False, False, "lift the peg"),
            Keyframe(np.array([hx, hy, CARRY_Z_M]), q, False, False, "carry it over the hole"),
            Keyframe(np.array([hx, hy, BLOCK_HEIGHT_M + HOVER_M + below]), q, False, True, "hover over the hole"),
            Keyframe(np.array([hx, hy, BLOCK_HEIGHT_M - INSERT_DEPTH_M + below]), q, True, True, "insert and let go"),
            Keyframe(np.array([hx, hy, CARRY_Z_M]), q, True, False, "retreat"),
        ]
