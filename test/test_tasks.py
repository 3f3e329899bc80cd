"""The task registry and stack_blocks, without ROS."""
from __future__ import annotations

import numpy as np
import pybullet as pb
import pytest

from rvt_ros.sim import tasks
from rvt_ros.sim.tasks.stack_blocks import BLOCK_SIZE_M, PLATFORM_HEIGHT_M


@pytest.fixture
def client():
    c = pb.connect(pb.DIRECT)
    yield c
    pb.disconnect(c)


def test_registry():
    assert "stack_blocks" in tasks.task_names()
    t = tasks.get_task("stack_blocks")
    assert t.num_variations() == 60
    with pytest.raises(ValueError, match="unknown task"):
        tasks.get_task("no_such_task")
    with pytest.raises(ValueError, match="variation"):
        t.descriptions(60)
    with pytest.raises(ValueError, match="twice"):
        tasks.register(type(t))


def test_stack_blocks_variations_and_language():
    t = tasks.get_task("stack_blocks")
    assert t.descriptions(0)[0] == "stack 2 red blocks"
    assert t.descriptions(2)[0] == "stack 4 red blocks"
    assert t.descriptions(4)[0] == "stack 3 maroon blocks"
    firsts = {t.descriptions(v)[0] for v in range(t.num_variations())}
    assert len(firsts) == 60, "every variation has its own goal"


def test_build_is_a_pure_function_of_task_variation_seed(client):
    a = tasks.build_task(client, "stack_blocks", 5, 11)
    pa = tasks.read_state(client, a).poses
    other = pb.connect(pb.DIRECT)
    try:
        b = tasks.build_task(other, "stack_blocks", 5, 11)
        pb_ = tasks.read_state(other, b).poses
    finally:
        pb.disconnect(other)
    assert [x.name for x in a.bodies] == [x.name for x in b.bodies]
    assert a.info == b.info and a.descriptions == b.descriptions
    for name in pa:
        assert np.array_equal(pa[name][0], pb_[name][0]) and np.array_equal(pa[name][1], pb_[name][1])
    c = tasks.build_task(client, "stack_blocks", 5, 12)
    pc = tasks.read_state(client, c).poses
    assert max(np.abs(pa[n][0] - pc[n][0]).max() for n in pa) > 0.01, "another seed, another layout"


def test_scene_layout(client):
    s = tasks.build_task(client, "stack_blocks", 1, 3)
    state = tasks.read_state(client, s)
    kinds = [b.kind for b in s.bodies]
    assert kinds.count("platform") == 1 and kinds.count("block") == 6
    colors = [b.attrs["color"] for b in s.bodies if b.kind == "block"]
    assert colors[:4] == ["red"] * 4 and "red" not in colors[4:]
    xy = np.array([state.poses[b.name][0][:2] for b in s.bodies])
    gaps = np.linalg.norm(xy[:, None] - xy[None], axis=-1) + np.eye(len(xy))
    assert gaps.min() >= 0.1 - 1e-9, "props do not overlap"
    for b in s.bodies:
        z = state.poses[b.name][0][2]
        assert z == pytest.approx(b.attrs["size_m"][2] / 2), "props stand on the table top (z = 0)"


def test_stack_blocks_success_predicate(client):
    s = tasks.build_task(client, "stack_blocks", 1, 0)  # stack 3 red blocks
    t = tasks.get_task("stack_blocks")
    state = tasks.read_state(client, s)
    assert not t.success(s, state)
    platform = state.poses["platform"][0]
    q = np.array([0, 0, 0, 1.0])

    def stack(names, offset=(0, 0)):
        poses = dict(state.poses)
        for k, n in enumerate(names):
            z = PLATFORM_HEIGHT_M + (k + 0.5) * BLOCK_SIZE_M
            poses[n] = (np.array([platform[0] + offset[0], platform[1] + offset[1], z]), q)
        return tasks.ObjectState(poses)

    assert t.success(s, stack(["block0", "block1", "block2"]))
    assert t.success(s, stack(["block3", "block1", "block0"], offset=(0.01, -0.01)))
    assert not t.success(s, stack(["block0", "block1"])), "only 2 of 3"
    assert not t.success(s, stack(["block0", "block1", "block4"])), "a distractor does not count"
    assert not t.success(s, stack(["block0", "block1", "block2"], offset=(0.2, 0))), "not on the platform"
