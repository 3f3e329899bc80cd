"""stack_blocks: "stack N <colour> blocks" on the grey stacking platform.

Variation v picks the colour COLOR_NAMES[v // 3] and the count N = 2 + v % 3 (60 variations, as
in RLBench). The scene holds 4 blocks of the target colour, 2 distractor blocks of other colours
and a thin static platform. Success: N target blocks form a stack on the platform, one per layer
from the platform up, and the gripper has let go (as RLBench's NothingGrasped): its finger gap is
not that of a block held between the fingers.
"""
from __future__ import annotations

import numpy as np

from rvt_ros.sim.tasks.base import Body, Keyframe, ObjectState, Task, TaskScene
from rvt_ros.sim.tasks.grasps import canonical_yaw, top_down_quaternion, yaw_of
from rvt_ros.sim.tasks.props import COLOR_NAMES, COLORS, box, sample_positions

BLOCK_SIZE_M = 0.05
PLATFORM_SIZE_M = 0.12
PLATFORM_HEIGHT_M = 0.005
NUM_TARGET_BLOCKS = 4
NUM_DISTRACTORS = 2
COUNTS = (2, 3, 4)
#: Free space between prop footprints, m: the open fingers need it beside a block.
FINGER_CLEARANCE_M = 0.03
#: Expert heights, m: approach above a block, carry height above the table, release above a layer.
APPROACH_M = 0.10
CARRY_Z_M = 0.30
RELEASE_ABOVE_M = 0.01
#: A block counts as on a layer if its centre is this close to the layer's height and over the platform.
LAYER_TOLERANCE_M = 0.01
#: The gripper holds a block while its finger gap is this close to the block's size.
HOLD_GAP_TOLERANCE_M = 0.01


class StackBlocks(Task):
    name = "stack_blocks"

    def num_variations(self) -> int:
        return len(COLOR_NAMES) * len(COUNTS)

    def _choice(self, variation: int) -> tuple[str, int]:
        self.check_variation(variation)
        return COLOR_NAMES[variation // len(COUNTS)], COUNTS[variation % len(COUNTS)]

    def descriptions(self, variation: int) -> list[str]:
        color, n = self._choice(variation)
        return [
            f"stack {n} {color} blocks",
            f"place {n} of the {color} cubes on top of each other",
            f"build a tall tower out of {n} {color} blocks",
            f"stack {n} {color} blocks on the grey platform",
        ]

    def build(self, client: int, variation: int, rng: np.random.Generator) -> tuple[list[Body], dict]:
        color, n = self._choice(variation)
        others = [c for c in COLOR_NAMES if c != color]
        distractor_colors = [others[i] for i in rng.choice(len(others), NUM_DISTRACTORS, replace=False)]
        count = 1 + NUM_TARGET_BLOCKS + NUM_DISTRACTORS
        # Footprint radii: half diagonals of the platform and of the blocks; 3 cm between them for the fingers.
        radii = [PLATFORM_SIZE_M / np.sqrt(2)] + [BLOCK_SIZE_M / np.sqrt(2)] * (count - 1)
        xy = sample_positions(rng, radii, clearance_m=FINGER_CLEARANCE_M)
        yaws = rng.uniform(-np.pi / 4, np.pi / 4, size=count)
        bodies = []
        half = PLATFORM_SIZE_M / 2
        platform = box(
            client, [half, half, PLATFORM_HEIGHT_M / 2], [*xy[0], PLATFORM_HEIGHT_M / 2], yaws[0],
            rgb=(0.25, 0.25, 0.25), mass_kg=0.0,
        )
        bodies.append(Body("platform", "platform", platform, attrs={"size_m": [PLATFORM_SIZE_M] * 2 + [PLATFORM_HEIGHT_M]}))
        colors = [color] * NUM_TARGET_BLOCKS + distractor_colors
        h = BLOCK_SIZE_M / 2
        for k, c in enumerate(colors):
            body = box(client, [h, h, h], [*xy[k + 1], h], yaws[k + 1], rgb=COLORS[c], mass_kg=0.1)
            bodies.append(Body(f"block{k}", "block", body, attrs={"color": c, "size_m": [BLOCK_SIZE_M] * 3}))
        info = {
            "color": color,
            "count": n,
            "targets": [f"block{k}" for k in range(NUM_TARGET_BLOCKS)],
            "distractors": [f"block{k}" for k in range(NUM_TARGET_BLOCKS, NUM_TARGET_BLOCKS + NUM_DISTRACTORS)],
        }
        return bodies, info

    def success(self, scene: TaskScene, state: ObjectState) -> bool:
        platform_xy = np.asarray(state.poses["platform"][0][:2])
        layers = set()
        for name in scene.info["targets"]:
            pos = np.asarray(state.poses[name][0])
            # Over the platform (its half size, plus some overhang a stable stack still allows).
            if np.max(np.abs(pos[:2] - platform_xy)) > PLATFORM_SIZE_M / 2:
                continue
            layer = (pos[2] - PLATFORM_HEIGHT_M) / BLOCK_SIZE_M - 0.5
            k = int(round(layer))
            if k >= 0 and abs(layer - k) * BLOCK_SIZE_M <= LAYER_TOLERANCE_M:
                layers.add(k)
        holding = abs(float(np.sum(state.fingers_m)) - BLOCK_SIZE_M) < HOLD_GAP_TOLERANCE_M
        return not holding and all(k in layers for k in range(scene.info["count"]))

    def expert(self, scene: TaskScene, state: ObjectState) -> list[Keyframe]:
        """For each of the `count` target blocks nearest the platform: approach, grasp (close),
        lift, carry over the platform, place on the next layer (open), retreat. 6 keyframes each."""
        platform_pos, platform_quat = state.poses["platform"]
        place_yaw = canonical_yaw(yaw_of(platform_quat))
        targets = sorted(
            scene.info["targets"], key=lambda n: float(np.linalg.norm(state.poses[n][0][:2] - platform_pos[:2]))
        )[: scene.info["count"]]
        keyframes = []
        px, py = float(platform_pos[0]), float(platform_pos[1])
        for layer, name in enumerate(targets):
            pos, quat = state.poses[name]
            grasp = top_down_quaternion(canonical_yaw(yaw_of(quat)))
            place = top_down_quaternion(place_yaw)
            x, y, z = (float(v) for v in pos)
            layer_z = PLATFORM_HEIGHT_M + (layer + 0.5) * BLOCK_SIZE_M
            keyframes += [
                Keyframe(np.array([x, y, z + APPROACH_M]), grasp, True, False, f"approach {name}"),
                Keyframe(np.array([x, y, z]), grasp, False, True, f"grasp {name}"),
                Keyframe(np.array([x, y, CARRY_Z_M]), grasp, False, False, f"lift {name}"),
                Keyframe(np.array([px, py, CARRY_Z_M]), place, False, False, f"carry {name} over the platform"),
                Keyframe(np.array([px, py, layer_z + RELEASE_ABOVE_M]), place, True, True, f"place {name} on layer {layer}"),
                Keyframe(np.array([px, py, CARRY_Z_M]), place, True, False, "retreat"),
            ]
        return keyframes
