"""The camera mirror: a render-only pybullet DIRECT world that shows whatever state it is given.

camera_node keeps one. It rebuilds the scene when the episode (task, variation, seed, start)
changes, and renders a frame set from one SceneState, so every image of the set shows the same
instant and physics never waits for rendering.

    mirror = Mirror()
    mirror.ensure("stack_blocks", 0, 0, start_s=0.0)
    frames = mirror.render(state, camera_specs())     # state: rvt_ros.sim.world.SceneState
"""
from __future__ import annotations

import pybullet as pb

from rvt_ros.sim import tasks
from rvt_ros.sim.camera import Frame, render_frames
from rvt_ros.sim.world import Scene, SceneState, build_scene


class Mirror:
    def __init__(self, robot_visual: str = "simple"):
        """robot_visual: the Panda's looks; the same as the physics world's (default "simple")."""
        self.robot_visual = robot_visual
        self.client = pb.connect(pb.DIRECT)
        self.scene: Scene | None = None
        self.key: tuple | None = None

    def ensure(self, task: str, variation: int, seed: int, start_s: float = 0.0) -> bool:
        """Build (task, variation, seed) unless it is already built for this start; True if rebuilt.
        Raises ValueError (unknown task or variation) and keeps the old scene then."""
        key = (task, int(variation), int(seed), float(start_s))
        if key == self.key:
            return False
        tasks.get_task(task).check_variation(int(variation))  # refuse before dropping the old scene
        if int(seed) < 0:
            raise ValueError(f"seed must be >= 0, got {seed}")
        pb.resetSimulation(physicsClientId=self.client)
        self.scene, self.key = None, None
        self.scene = build_scene(
            self.client, task, int(variation), int(seed), physics=False, robot_visual=self.robot_visual
        )
        self.key = key
        return True

    @property
    def start_s(self) -> float:
        return self.key[3] if self.key else 0.0

    def render(self, state: SceneState, specs) -> dict[str, Frame]:
        """Pose the mirror as `state` and render every spec; frames are stamped state.time_s."""
        if self.scene is None:
            raise RuntimeError("the mirror has no scene yet (no /sim/episode)")
        self.scene.apply(state)
        return render_frames(self.scene, specs, state.time_s)

    def close(self) -> None:
        if pb.isConnected(self.client):
            pb.disconnect(self.client)
