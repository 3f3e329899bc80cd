"""The task suite: a registry of Task objects by name, and the pure scene function.

    from rvt_ros.sim import tasks
    tasks.task_names()                        # ("stack_blocks", ...)
    task = tasks.get_task("stack_blocks")
    scene = tasks.build_task(client, "stack_blocks", variation=0, seed=3)   # -> TaskScene
    task.success(scene, tasks.read_state(client, scene, fingers_m))
    keyframes = task.expert(scene, tasks.read_state(client, scene))   # list[Keyframe]

A new task is a module here with a Task subclass decorated by @register (and imported below).
"""
from __future__ import annotations

import numpy as np
import pybullet as pb

from rvt_ros.sim.tasks.base import Body, Keyframe, ObjectState, Task, TaskScene

_REGISTRY: dict[str, Task] = {}


def register(cls: type[Task]) -> type[Task]:
    """Class decorator: add a Task subclass to the suite under cls.name."""
    if cls.name in _REGISTRY:
        raise ValueError(f"task {cls.name!r} registered twice")
    _REGISTRY[cls.name] = cls()
    return cls


def task_names() -> tuple[str, ...]:
    return tuple(_REGISTRY)


def get_task(name: str) -> Task:
    try:
        return _REGISTRY[name]
    except KeyError:
        raise ValueError(f"unknown task {name!r}; known: {', '.join(_REGISTRY)}") from None


def variation_for_seed(task: str, seed: int, variations=None) -> int:
    """The variation of seed `seed`'s scene when a run cycles through `variations` (None: all of the
    task's): variations[seed % len(variations)]. Generation and evaluation share this rule."""
    vs = [int(v) for v in variations] if variations else list(range(get_task(task).num_variations()))
    return vs[int(seed) % len(vs)]


def scene_rng(seed: int, variation: int) -> np.random.Generator:
    """The only randomness a scene may use: a function of (seed, variation)."""
    return np.random.default_rng(np.random.SeedSequence([int(seed), int(variation)]))


def build_task(client: int, task: str, variation: int, seed: int) -> TaskScene:
    """Build task props for (task, variation, seed) into pybullet `client` -> TaskScene.
    Pure: the same arguments give the same bodies, poses and info in any client."""
    t = get_task(task)
    t.check_variation(variation)
    if seed < 0:
        raise ValueError(f"seed must be >= 0, got {seed}")
    bodies, info = t.build(client, variation, scene_rng(seed, variation))
    return TaskScene(task, int(variation), int(seed), t.descriptions(variation), bodies, info)


def read_state(client: int, scene: TaskScene, fingers_m=(0.0, 0.0)) -> ObjectState:
    """The true ObjectState of the scene's bodies in `client`."""
    poses, joints = {}, {}
    for b in scene.bodies:
        pos, quat = pb.getBasePositionAndOrientation(b.body_id, physicsClientId=client)
        poses[b.name] = (np.array(pos), np.array(quat))
        for name, j in zip(b.joints, b.joint_indices):
            joints[name] = pb.getJointState(b.body_id, j, physicsClientId=client)[0]
    return ObjectState(poses, joints, np.asarray(fingers_m, dtype=float))


# The suite. Import order is registry order.
from rvt_ros.sim.tasks.stack_blocks import StackBlocks  # noqa: E402
from rvt_ros.sim.tasks.open_drawer import OpenDrawer  # noqa: E402
from rvt_ros.sim.tasks.slide_block_to_target import SlideBlockToTarget  # noqa: E402
from rvt_ros.sim.tasks.push_buttons import PushButtons  # noqa: E402
from rvt_ros.sim.tasks.place_in_tray import PlaceInTray  # noqa: E402
from rvt_ros.sim.tasks.put_item_in_drawer import PutItemInDrawer  # noqa: E402
from rvt_ros.sim.tasks.turn_tap import TurnTap  # noqa: E402
from rvt_ros.sim.tasks.insert_peg import InsertPeg  # noqa: E402

for _cls in (StackBlocks, OpenDrawer, SlideBlockToTarget, PushButtons, PlaceInTray, PutItemInDrawer, TurnTap, InsertPeg):
    register(_cls)

__all__ = [
    "Body", "Keyframe", "ObjectState", "Task", "TaskScene", "register", "task_names", "get_task", "variation_for_seed", "scene_rng",
    "build_task", "read_state",
]
