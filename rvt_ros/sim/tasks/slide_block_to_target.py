"""slide_block_to_target: push the block (without grasping it) onto the <colour> target square.

Variations (4): the target's colour (red, lime, blue, yellow); a second target square of another
of these colours is the distractor, plus one distractor block of a random other colour. Layout
per seed: the block (5 cm, yaw in [-45, 45] deg) at x in [0.42, 0.55] m, y in [-0.12, 0.12] m;
the goal target at 0.12..0.20 m from it in any direction that keeps it in the prop area; targets
are flat visual squares (no collision) of TARGET_M. Success: the block's centre lies within
SUCCESS_M (per axis, in the target's frame) of the goal target's centre and on the table.
Expert: a stop above the asked target first, so that the colour word decides a keyframe on one
object; then the run-up behind the block, the push and the retreat.
Perturbed expert (generate --recovery): the run-up turned about the block, so the push misses.
"""
from __future__ import annotations

from dataclasses import replace

import numpy as np
import pybullet as pb

from rvt_ros.sim.tasks.base import Body, Keyframe, ObjectState, Task, TaskScene
from rvt_ros.sim.tasks.grasps import canonical_yaw, top_down_quaternion, yaw_of
from rvt_ros.sim.tasks.props import AREA_X, AREA_Y, COLOR_NAMES, COLORS, box

TARGET_COLORS = ("red", "lime", "blue", "yellow")
BLOCK_M = 0.05
TARGET_M = 0.10
TARGET_THICK_M = 0.002
SUCCESS_M = 0.04
#: Expert: fingertip height while pushing, the run-up behind the block, approach height, m.
PUSH_Z_M = 0.02
RUN_UP_M = 0.035
FINGER_HALF_M = 0.01
APPROACH_M = 0.10
#: Expert: the yaw of its stop over the asked target, that of franka.Q_READY's tool, rad. A yaw
#: that is the same in every scene: the policy keeps a yaw well and reads an object's poorly
#: (docs/experiments/E015).
STOP_YAW_RAD = 0.0
#: perturbed_expert: how far its run-up is turned about the block, either way, deg.
RUN_UP_ERROR_DEG = (25.0, 60.0)


def flat_square(client: int, size_m: float, xy, yaw_rad: float, rgb, thick_m: float = TARGET_THICK_M) -> int:
    """A visual-only (no collision) flat square lying on the table: a target marker."""
    vis = pb.createVisualShape(pb.GEOM_BOX, halfExtents=[size_m / 2, size_m / 2, thick_m / 2],
                               rgbaColor=[*rgb, 1.0], physicsClientId=client)
    return pb.createMultiBody(0.0, -1, vis, basePosition=[xy[0], xy[1], thick_m / 2],
                              baseOrientation=pb.getQuaternionFromEuler([0, 0, yaw_rad]), physicsClientId=client)


class SlideBlockToTarget(Task):
    name = "slide_block_to_target"

    def num_variations(self) -> int:
        return len(TARGET_COLORS)

    def descriptions(self, variation: int) -> list[str]:
        self.check_variation(variation)
        c = TARGET_COLORS[variation]
        return [
            f"slide the block to the {c} target",
            f"push the block onto the {c} square",
            f"slide the block towards the {c} plane",
            f"move the block to the {c} target without picking it up",
        ]

    def build(self, client: int, variation: int, rng: np.random.Generator) -> tuple[list[Body], dict]:
        goal_color = TARGET_COLORS[variation]
        other_color = [c for c in TARGET_COLORS if c != goal_color][rng.integers(3)]
        block_xy = np.array([rng.uniform(0.42, 0.55), rng.uniform(-0.12, 0.12)])
        lo, hi = np.array([AREA_X[0], AREA_Y[0]]) + 0.06, np.array([AREA_X[1], AREA_Y[1]]) - 0.06
        for _ in range(1000):
            a, d = rng.uniform(-np.pi, np.pi), rng.uniform(0.12, 0.20)
            goal = block_xy + d * np.array([np.cos(a), np.sin(a)])
            b = rng.uniform(-np.pi, np.pi)
            other = block_xy + rng.uniform(0.14, 0.20) * np.array([np.cos(b), np.sin(b)])
            if (np.all((goal > lo) & (goal < hi)) and np.all((other > lo) & (other < hi))
                    and np.linalg.norm(goal - other) > TARGET_M * 1.5):
                break
        else:
            raise RuntimeError("slide_block_to_target: no layout")
        bodies = [
            Body("target", "target", flat_square(client, TARGET_M, goal, rng.uniform(-np.pi / 4, np.pi / 4), COLORS[goal_color]),
                 attrs={"color": goal_color, "size_m": [TARGET_M, TARGET_M, TARGET_THICK_M]}),
            Body("distractor_target", "target",
                 flat_square(client, TARGET_M, other, rng.uniform(-np.pi / 4, np.pi / 4), COLORS[other_color]),
                 attrs={"color": other_color, "size_m": [TARGET_M, TARGET_M, TARGET_THICK_M]}),
        ]
        h = BLOCK_M / 2
        bodies.append(Body("block", "block", box(client, [h, h, h], [*block_xy, h], rng.uniform(-np.pi / 4, np.pi / 4),
                                                 rgb=COLORS["gray"], mass_kg=0.1),
                           attrs={"color": "gray", "size_m": [BLOCK_M] * 3}))
        # A distractor block away from the push line and the goal.
        away = [c for c in COLOR_NAMES if c not in TARGET_COLORS and c != "gray"]
        for _ in range(1000):
            p = np.array([rng.uniform(AREA_X[0], AREA_X[1]), rng.uniform(AREA_Y[0], AREA_Y[1])])
            seg = goal - block_xy
            t = np.clip(np.dot(p - block_xy, seg) / np.dot(seg, seg), -0.5, 1.0)
            if (np.linalg.norm(p - (block_xy + t * seg)) > 0.14 and np.linalg.norm(p - other) > 0.12):
                break
        else:
            raise RuntimeError("slide_block_to_target: no room for the distractor block")
        c = away[rng.integers(len(away))]
        bodies.append(Body("distractor", "block", box(client, [h, h, h], [*p, h], rng.uniform(-np.pi / 4, np.pi / 4),
                                                      rgb=COLORS[c], mass_kg=0.1),
                           attrs={"color": c, "size_m": [BLOCK_M] * 3}))
        return bodies, {"color": goal_color, "block": "block", "target": "target",
                        "distractors": ["distractor_target", "distractor"]}

    def success(self, scene: TaskScene, state: ObjectState) -> bool:
        bp = np.asarray(state.poses["block"][0])
        tp, tq = state.poses["target"]
        yaw = yaw_of(tq)
        d = bp[:2] - np.asarray(tp[:2])
        c, s = np.cos(yaw), np.sin(yaw)
        local = np.array([c * d[0] + s * d[1], -s * d[0] + c * d[1]])
        return bool(np.all(np.abs(local) <= SUCCESS_M) and bp[2] < BLOCK_M)

    def expert(self, scene: TaskScene, state: ObjectState) -> list[Keyframe]:
        """Closed fingers above the asked target at the ready pose's yaw; then behind the block,
        one straight push that ends with the block's centre on the target's, and up."""
        b = np.asarray(state.poses["block"][0])
        t = np.asarray(state.poses["target"][0])
        d = (t[:2] - b[:2]) / np.linalg.norm(t[:2] - b[:2])
        # Fingers side by side across the push direction: a wider pad, less spin.
        q = top_down_quaternion(canonical_yaw(float(np.arctan2(d[1], d[0])), np.pi))
        reach = BLOCK_M / 2 + FINGER_HALF_M
        start = np.array([*(b[:2] - (reach + RUN_UP_M) * d), PUSH_Z_M])
        end = np.array([*(t[:2] - reach * d), PUSH_Z_M])
        up = np.array([0, 0, APPROACH_M])
        return [
            Keyframe(np.array([*t[:2], PUSH_Z_M]) + up, top_down_quaternion(STOP_YAW_RAD), False, False,
                     "above the asked target, fingers closed"),
            Keyframe(start + up, q, False, False, "above the run-up"),
            Keyframe(start, q, False, True, "down behind the block"),
            Keyframe(end, q, False, True, "push the block onto the target"),
            Keyframe(end + up, q, False, False, "retreat"),
        ]

    def perturbed_expert(self, scene: TaskScene, state: ObjectState, rng: np.random.Generator) -> list[Keyframe]:
        """The expert with its run-up turned about the block by RUN_UP_ERROR_DEG either way, the
        policy's commonest miss: the push then meets the block off its line. The two run-up
        keyframes are marked perturbed; the stop, the push and the retreat are the expert's."""
        plan = self.expert(scene, state)
        b = np.asarray(state.poses["block"][0])[:2]
        a = np.deg2rad(rng.uniform(*RUN_UP_ERROR_DEG)) * rng.choice([-1.0, 1.0])
        turn = np.array([[np.cos(a), -np.sin(a)], [np.sin(a), np.cos(a)]])

        def turned(k: Keyframe) -> Keyframe:
            p = np.array(k.position, float)
            p[:2] = b + turn @ (p[:2] - b)
            return replace(k, position=p, name=f"{k.name} (turned {np.rad2deg(a):+.0f} deg)", perturbed=True)

        return plan[:1] + [turned(k) for k in plan[1:3]] + plan[3:]
