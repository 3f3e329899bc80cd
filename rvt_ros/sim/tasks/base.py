"""What a task is: variations, language, a scene builder and a success predicate over the true state.

A scene is a pure function of (task, variation, seed): `Task.build(client, variation, rng)` gets a
numpy Generator seeded from (seed, variation) only, so the sim's physics world, the camera
mirror and the in-process tools all build exactly the same bodies at the same poses.
"""
from __future__ import annotations

from abc import ABC, abstractmethod
from dataclasses import dataclass, field
from typing import ClassVar

import numpy as np


@dataclass
class Body:
    """One task prop in a pybullet client.

    name: unique in the scene ("block0"); kind: what it is ("block", "platform", "drawer", ...);
    body_id: pybullet body id in the client it was built into; joints: the prop's articulated joints
    as published on /sim/object_joints ("<body>/<joint>") with their pybullet joint indices;
    attrs: JSON-able facts for /sim/episode (colour, size_m, ...).
    """

    name: str
    kind: str
    body_id: int
    joints: tuple[str, ...] = ()
    joint_indices: tuple[int, ...] = ()
    attrs: dict = field(default_factory=dict)

    def to_dict(self) -> dict:
        return {"name": self.name, "kind": self.kind, "joints": list(self.joints), **self.attrs}


@dataclass
class ObjectState:
    """The true state a success predicate reads.

    poses: body name -> (position (3,) m, quaternion (4,) x,y,z,w) in panda_link0;
    joints: "<body>/<joint>" -> position (rad or m); fingers_m: (2,) finger positions, m.
    """

    poses: dict[str, tuple[np.ndarray, np.ndarray]]
    joints: dict[str, float] = field(default_factory=dict)
    fingers_m: np.ndarray = field(default_factory=lambda: np.zeros(2))


@dataclass
class TaskScene:
    """A built task: what (task, variation, seed) made, in one client. `info` is the task's own
    JSON-able record of what it chose (e.g. the target colour), read back by success()."""

    task: str
    variation: int
    seed: int
    descriptions: list[str]
    bodies: list[Body]
    info: dict = field(default_factory=dict)

    @property
    def description(self) -> str:
        """The canonical language goal (the first description)."""
        return self.descriptions[0]

    def body(self, name: str) -> Body:
        for b in self.bodies:
            if b.name == name:
                return b
        raise KeyError(name)


@dataclass
class Keyframe:
    """One scripted-expert action, with the field names of the policy's KeyframeAction:
    move the tool frame (panda_grasptarget) to `position` (3,) m / `quaternion` (4,) x,y,z,w in
    panda_link0, then set the gripper (`gripper_open`). `ignore_collisions`: the motion may touch
    the scene (RVT's flag: approaching and placing). `name` says what it is, for logs.
    `perturbed`: an error put in on purpose (Task.perturbed_expert), executed but not to be learned."""

    position: np.ndarray
    quaternion: np.ndarray
    gripper_open: bool
    ignore_collisions: bool = False
    name: str = ""
    perturbed: bool = False

    def to_dict(self) -> dict:
        return {
            "position": [float(v) for v in self.position],
            "quaternion": [float(v) for v in self.quaternion],
            "gripper_open": bool(self.gripper_open),
            "ignore_collisions": bool(self.ignore_collisions),
        }


class Task(ABC):
    """One task of the suite. Subclasses set `name` and implement the four abstract methods, and
    `expert` where a scripted demonstration exists.
    """

    name: ClassVar[str]

    @abstractmethod
    def num_variations(self) -> int:
        """How many variations (0 .. n-1)."""

    @abstractmethod
    def descriptions(self, variation: int) -> list[str]:
        """Language goals for a variation; the first is canonical, the rest are paraphrases."""

    @abstractmethod
    def build(self, client: int, variation: int, rng: np.random.Generator) -> tuple[list[Body], dict]:
        """Create the props in pybullet `client` (table and robot already exist; table top z = 0).
        Draw every random choice from `rng`. Returns (bodies, info)."""

    @abstractmethod
    def success(self, scene: TaskScene, state: ObjectState) -> bool:
        """True when the goal of `scene` holds in `state`."""

    def expert(self, scene: TaskScene, state: ObjectState) -> list[Keyframe]:
        """Scripted demonstration from the true `state`: keyframes that solve the task when
        executed in order. Tasks without one raise NotImplementedError."""
        raise NotImplementedError(f"task {self.name} has no scripted expert")

    def perturbed_expert(self, scene: TaskScene, state: ObjectState, rng: np.random.Generator) -> list[Keyframe]:
        """The expert with a mistake of the kind a policy makes, its wrong keyframes marked
        `perturbed`. A recovery demonstration (rvt_ros.episode.deciders.ExpertDecider) plans again after
        it from the state it left, so that the data shows what to do after a miss. Tasks without
        one raise NotImplementedError."""
        raise NotImplementedError(f"task {self.name} has no perturbed expert")

    def on_physics_step(self, client: int, scene: TaskScene) -> None:
        """Called by the World after every physics step. For goals about the order of events, which
        one ObjectState cannot show: record them in scene.info for success() to read. Most tasks
        need nothing here."""

    def check_variation(self, variation: int) -> None:
        if not 0 <= variation < self.num_variations():
            raise ValueError(f"task {self.name}: variation {variation} not in 0..{self.num_variations() - 1}")
