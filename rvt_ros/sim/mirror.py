"""The camera mirror: a render-only pybullet DIRECT world that shows whatever state it is given.

camera_node keeps one. It rebuilds the scene when the episode (task, variation, seed, start)
changes, and renders a frame set from one SceneState, so every image of the set shows the same
instant and physics never waits for rendering.

    mirror = Mirror(processes=2)
    mirror.ensure("stack_blocks", 0, 0, start_s=0.0)
    frames = mirror.render(state, camera_specs())     # state: rvt_ros.sim.world.SceneState

With processes > 1 the cameras are shared out among this process and processes - 1 helper
processes, each with a mirror of its own, and rendered at the same time: pybullet's renderer
holds the GIL, so threads would take turns.
"""
from __future__ import annotations

import multiprocessing

import pybullet as pb

from rvt_ros.sim import tasks
from rvt_ros.sim.camera import Frame, render_frames
from rvt_ros.sim.state import SceneState
from rvt_ros.sim.world import Scene, build_scene


class Mirror:
    def __init__(self, robot_visual: str = "simple", processes: int = 1):
        """robot_visual: the Panda's looks; the same as the physics world's (default "simple").
        processes: how many processes render a frame set's cameras (>= 1; see the module docstring)."""
        if processes < 1:
            raise ValueError(f"processes must be >= 1, got {processes}")
        self.robot_visual = robot_visual
        self.client = pb.connect(pb.DIRECT)
        self.scene: Scene | None = None
        self.key: tuple | None = None
        # spawned, not forked: the parent may run DDS threads (camera_node)
        context = multiprocessing.get_context("spawn")
        self.helpers = [_Helper(context, robot_visual) for _ in range(processes - 1)]

    def ensure(self, task: str, variation: int, seed: int, start_s: float = 0.0) -> bool:
        """Build (task, variation, seed) unless it is already built for this start; True if rebuilt.
        Raises ValueError (unknown task or variation) and keeps the old scene then."""
        key = (task, int(variation), int(seed), float(start_s))
        if key == self.key:
            return False
        tasks.get_task(task).check_variation(int(variation))  # refuse before dropping the old scene
        if int(seed) < 0:
            raise ValueError(f"seed must be >= 0, got {seed}")
        asked = [h for h in list(self.helpers) if self._send(h, "ensure", key)]  # they build while this process does
        try:
            self._build(key)
        finally:
            self._gather(asked)
        return True

    def _build(self, key: tuple) -> None:
        pb.resetSimulation(physicsClientId=self.client)
        self.scene, self.key = None, None
        task, variation, seed, _ = key
        self.scene = build_scene(self.client, task, variation, seed, physics=False, robot_visual=self.robot_visual)
        self.key = key

    @property
    def start_s(self) -> float:
        return self.key[3] if self.key else 0.0

    def render(self, state: SceneState, specs) -> dict[str, Frame]:
        """Pose the mirror as `state` and render every spec; frames are stamped state.time_s.
        Raises ValueError when the state does not fit the scene."""
        if self.scene is None:
            raise RuntimeError("the mirror has no scene yet (no /sim/episode)")
        specs = list(specs)
        shares = [specs[i::len(self.helpers) + 1] for i in range(len(self.helpers) + 1)]
        here, asked = list(shares[0]), []  # asked: (helper, its share)
        for helper, share in zip(list(self.helpers), shares[1:]):
            if share and self._send(helper, "render", (state, share)):
                asked.append((helper, share))
            else:
                here += share
        try:
            frames = self._render_here(state, here)
        finally:
            answers = self._gather([helper for helper, _ in asked])
        for (_, share), answer in zip(asked, answers):
            frames.update(answer if answer is not None else self._render_here(state, share))  # None: it died
        return {spec.name: frames[spec.name] for spec in specs}

    def _render_here(self, state: SceneState, specs) -> dict[str, Frame]:
        self.scene.apply(state)
        return render_frames(self.scene, specs, state.time_s)

    def _send(self, helper: "_Helper", kind: str, payload) -> bool:
        """Ask a helper; one that died is dropped (False: this process does its share)."""
        if helper.send(kind, payload):
            return True
        self._drop(helper)
        return False

    def _drop(self, helper: "_Helper") -> None:
        self.helpers.remove(helper)
        helper.close()

    def _gather(self, asked: list["_Helper"]) -> list:
        """Every asked helper's reply, in order, before raising the first error among them (a reply
        left unread would answer the next request). A helper that died is dropped: None."""
        answers, error = [], None
        for helper in asked:
            try:
                answers.append(helper.receive())
            except (EOFError, OSError):
                self._drop(helper)
                answers.append(None)
            except Exception as e:
                error = error or e
                answers.append(None)
        if error is not None:
            raise error
        return answers

    def close(self) -> None:
        for helper in self.helpers:
            helper.close()
        self.helpers = []
        if pb.isConnected(self.client):
            pb.disconnect(self.client)


class _Helper:
    """One helper process with a Mirror of its own, asked over a pipe: ("ensure", key) and
    ("render", (state, specs)); it answers with the result or the exception it raised."""

    def __init__(self, context, robot_visual: str):
        self.conn, child = context.Pipe()
        self.process = context.Process(target=_serve, args=(child, robot_visual), daemon=True)
        self.process.start()
        child.close()

    def send(self, kind: str, payload) -> bool:
        try:
            self.conn.send((kind, payload))
            return True
        except OSError:  # a helper that died: a broken pipe
            return False

    def receive(self):
        ok, value = self.conn.recv()
        if not ok:
            raise value
        return value

    def close(self) -> None:
        try:
            self.conn.send(("close", None))
        except OSError:  # a helper that died: a broken pipe
            pass
        self.process.join(timeout=2.0)
        if self.process.is_alive():
            self.process.kill()
        self.conn.close()


def _serve(conn, robot_visual: str) -> None:
    """A helper's loop (see _Helper)."""
    mirror = Mirror(robot_visual)
    while True:
        try:
            kind, payload = conn.recv()
        except (EOFError, OSError):
            return
        if kind == "close":
            mirror.close()
            return
        try:
            if kind == "ensure":
                mirror._build(payload)
                conn.send((True, True))
            else:
                state, specs = payload
                conn.send((True, mirror._render_here(state, specs)))
        except Exception as e:  # the caller re-raises it (ValueError: a state that does not fit)
            conn.send((False, e))
