"""Bags -> keyframe samples: the stack_blocks expert run through the real executor and physics in this
process, written with the bag writer exactly as a live recording has it, then read back."""
from __future__ import annotations

import json
import shutil
import uuid
from pathlib import Path

import numpy as np
import pytest

from rvt_ros.core import topics
from rvt_ros.data import messages as M
from rvt_ros.data.bag import BagWriter
from rvt_ros.data.dataset import BagDataset, DatasetConfig, MissingTopicError, load_samples
from rvt_ros.perception.fusion import CameraFrame, fuse
from rvt_ros.policy.proprio import make_proprio

CAMERAS = ("front", "wrist")


def record_expert_bag(path: Path, seed: int = 3, cameras=CAMERAS, max_keyframes: int = 6, actions: bool = True,
                      frame_period_s: float = 0.25, size: int = 64) -> dict:
    """Run the stack_blocks expert through Executor + World; write /rvt/action (unless actions=False),
    the trajectories, joint states at 120 Hz, frame sets every frame_period_s and at every decision.
    Returns what happened: actions, frames {stamp: {name: Frame}}, settled tool poses."""
    from rvt_ros.control.executor import ArmGoal, Executor, HandGoal, Status
    from rvt_ros.sim import tasks
    from rvt_ros.sim.camera import camera_specs
    from rvt_ros.sim.world import World

    world = World("stack_blocks", 0, seed)
    specs = camera_specs(list(cameras), size, size)
    ex = Executor()
    frames_at: dict[float, dict] = {}
    done = {"actions": [], "frames": frames_at, "settled_pose": [], "statuses": []}
    try:
        bag = BagWriter(path)
        M.add_standard_topics(bag, cameras)
        ns = lambda: int(round(world.time_s * 1e9))  # noqa: E731
        M.write_json(bag, "/sim/episode", world.episode(), ns(), schema="sim_episode")
        description = world.scene.task.description
        bag.write_msg("/rvt/command", ns(), M.string(description))

        def capture() -> float:
            frames = world.frames(specs)
            frames_at[world.time_s] = frames
            M.write_frames(bag, frames)
            return world.time_s

        def state() -> None:
            snap = world.snapshot()
            M.write_state(bag, snap)
            ex.joint_state(snap.joint_names, snap.joint_position, snap.joint_velocity, snap.time_s)

        def apply(outs) -> Status | None:
            final = None
            for o in outs:
                if isinstance(o, ArmGoal):
                    world.arm.submit(list(o.joint_names), o.times_s, o.positions, o.velocities, o.accelerations, now_s=world.time_s)
                    M.write_trajectory(bag, topics.ARM_TRAJECTORY, o.joint_names, o.times_s, o.positions, ns(), o.velocities, o.accelerations)
                elif isinstance(o, HandGoal):
                    world.hand.submit(list(o.joint_names), o.times_s, o.positions, now_s=world.time_s)
                    M.write_trajectory(bag, topics.HAND_TRAJECTORY, o.joint_names, o.times_s, o.positions, ns())
                elif isinstance(o, Status):
                    M.write_json(bag, "/executor/status", o.message, ns())
                    done["statuses"].append(o.message)
                    if o.message["state"] in ("succeeded", "failed"):
                        final = o
            return final

        state()
        capture()
        world.step(24)
        state()
        keyframes = tasks.get_task("stack_blocks").expert(world.scene.task, world.scene.object_state())[:max_keyframes]
        next_frame = world.time_s + frame_period_s
        for k, kf in enumerate(keyframes):
            obs = capture()  # the frame set stamped after the previous action settled
            action = {"id": uuid.uuid4().hex[:8], "stamp": world.time_s, "observation_stamp": obs, "step": k,
                      "command": description, "source": "expert", **kf.to_dict()}
            if actions:
                M.write_json(bag, "/rvt/action", action, ns(), schema="keyframe_action")
            done["actions"].append(action)
            final = apply(ex.action(json.dumps(action), world.time_s))
            while final is None:
                world.step(2)
                state()
                if world.time_s >= next_frame:
                    capture()
                    next_frame = world.time_s + frame_period_s
                final = apply(ex.tick(world.time_s))
            assert final.message["state"] == "succeeded", final.message
            done["settled_pose"].append(ex.ik.forward(ex.q())[0])
        world.step(60)
        state()
        capture()
        bag.close()
    finally:
        world.close()
    return done


@pytest.fixture(scope="module")
def expert_bag(tmp_path_factory):
    root = tmp_path_factory.mktemp("expert")
    info = record_expert_bag(root / "stack_blocks_s3")
    return root / "stack_blocks_s3", info


def test_samples_pair_actions_to_their_observation_stamp(expert_bag, tmp_path):
    bag, info = expert_bag
    cfg = DatasetConfig(cameras=CAMERAS)
    ds = BagDataset([bag], cfg, cache_dir=tmp_path / "cache")
    assert len(ds) == len(info["actions"]) and not ds.skipped
    for k, action in enumerate(info["actions"]):
        s = ds[k]
        assert s.source == "action" and s.step == k
        assert s.observation_stamp == pytest.approx(action["observation_stamp"], abs=1e-9)
        np.testing.assert_allclose(s.position, action["position"], atol=1e-6)
        assert s.gripper_open == action["gripper_open"] and s.ignore_collisions == action["ignore_collisions"]
        assert s.command == action["command"]
        # the same fusion code over the frames taken at that stamp: identical cloud
        frames = info["frames"][action["observation_stamp"]]
        ref = fuse([CameraFrame(n, f.stamp_s, f.rgb, f.depth, f.K, f.pose) for n, f in frames.items()], cfg.workspace)
        np.testing.assert_array_equal(s.points, ref.points)
        np.testing.assert_allclose(s.colors, ref.colors, atol=0.5 / 255)  # cached colours are uint8
        assert len(s.points) > 100
        # proprio: gripper as commanded by the previous action, fingers at the observation, the step
        prev_open = info["actions"][k - 1]["gripper_open"] if k else True
        assert s.proprio[0] == (1.0 if prev_open else 0.0)
        assert s.proprio[3] == pytest.approx(make_proprio(prev_open, [0, 0], k, cfg.max_steps)[3])
    # the cache is used the second time (same samples, no bag reading)
    cached = list((tmp_path / "cache").glob("*.npz"))
    assert len(cached) == 1
    again = BagDataset([bag], cfg, cache_dir=tmp_path / "cache")
    np.testing.assert_array_equal(again[2].points, ds[2].points)
    assert again.episodes[0]["seed"] == 3 == ds.episodes[0]["seed"] and again.bag_of(2) == 0
    # any camera subset works: one camera gives fewer points at the same stamps
    one = load_samples(bag, DatasetConfig(cameras=("front",)))
    assert [s.observation_stamp for s in one] == [s.observation_stamp for s in (ds[i] for i in range(len(ds)))]
    assert all(len(a.points) < len(ds[i].points) for i, a in enumerate(one))


def test_a_linked_bag_shares_the_cache_and_names_its_own_path(expert_bag, tmp_path):
    """A folder of links to bags (a training set made from others) reads the cached samples, and
    the samples name the bag as listed, so training can map each sample to its bag."""
    from rvt_ros.learning.train import TrainConfig, load_data

    bag, _ = expert_bag
    cfg = DatasetConfig(cameras=CAMERAS)
    BagDataset([bag], cfg, cache_dir=tmp_path / "cache")
    (tmp_path / "linked").mkdir()
    (tmp_path / "linked" / bag.name).symlink_to(bag)
    linked = BagDataset([tmp_path / "linked"], cfg, cache_dir=tmp_path / "cache", keep_bags=0)
    assert len(list((tmp_path / "cache").glob("*.npz"))) == 1
    assert linked[0].bag == str(tmp_path / "linked" / bag.name) == str(linked.bags[0])
    ds, _, _, bag_of = load_data([tmp_path / "linked"], TrainConfig(cameras=list(CAMERAS)), tmp_path / "cache")
    assert bag_of == [0] * len(ds) and len(list((tmp_path / "cache").glob("*.npz"))) == 1  # from the cache


def test_heuristic_finds_every_action(expert_bag):
    bag, info = expert_bag
    samples = load_samples(bag, DatasetConfig(cameras=CAMERAS, keyframes="heuristic"))
    assert all(s.source == "heuristic" for s in samples)
    n = len(info["actions"])
    j = 0
    for k, action in enumerate(info["actions"]):  # in order: each action has a keyframe at its settled pose
        while j < len(samples) and not (np.linalg.norm(samples[j].position - info["settled_pose"][k]) < 0.005
                                        and samples[j].gripper_open == action["gripper_open"]):
            j += 1
        assert j < len(samples), f"action {k} ({action['gripper_open']=}) has no heuristic keyframe"
        j += 1
    assert n <= len(samples) <= 2 * n, f"{len(samples)} keyframes for {n} actions"
    # observations come from frame sets recorded in the bag, never later than the keyframe they lead to
    stamps = np.array(sorted(info["frames"]))
    assert all(np.min(np.abs(stamps - s.observation_stamp)) < 1e-6 for s in samples)
    assert all(a.observation_stamp < b.observation_stamp for a, b in zip(samples, samples[1:]))


def test_missing_topic_is_an_error_naming_it(expert_bag):
    bag, _ = expert_bag
    with pytest.raises(MissingTopicError, match="/cameras/left_shoulder/color/image_raw"):
        load_samples(bag, DatasetConfig(cameras=("front", "left_shoulder")))
    with pytest.raises(MissingTopicError, match="/cameras/left_shoulder"):
        BagDataset([bag], DatasetConfig(cameras=("left_shoulder",)), log=lambda *_: None)


def test_truncated_bag_is_skipped_with_a_report(expert_bag, tmp_path):
    bag, info = expert_bag
    root = tmp_path / "bags"
    shutil.copytree(bag, root / "a_good")
    shutil.copytree(bag, root / "b_truncated")
    mcap = next((root / "b_truncated").glob("*.mcap"))
    mcap.write_bytes(mcap.read_bytes()[: mcap.stat().st_size // 2])
    (root / "c_killed").mkdir()
    (root / "c_killed" / "c_killed.mcap").write_bytes(b"\x89MCAP0\r\n")
    reports = []
    ds = BagDataset([root], DatasetConfig(cameras=CAMERAS), log=reports.append)
    assert len(ds) == len(info["actions"])
    assert [Path(b).name for b, _ in ds.skipped] == ["b_truncated", "c_killed"]
    assert any("bag repair" in r for _, r in ds.skipped)
    assert len(reports) == 2


def test_bag_reads_like_a_live_recording(expert_bag):
    """The in-process bag carries the types and QoS a live recording has (latched calibration)."""
    from rvt_ros.data.bag import open_reader
    from rvt_ros.data.bag_tools import bag_summary

    bag, _ = expert_bag
    s = bag_summary(bag)
    assert s["topics"]["/cameras/front/camera_info"]["type"] == "sensor_msgs/msg/CameraInfo"
    assert s["topics"]["/panda_hand_controller/joint_trajectory"]["type"] == "trajectory_msgs/msg/JointTrajectory"
    assert s["episode"]["task"] == "stack_blocks" and s["episode"]["seed"] == 3
    with open_reader(bag) as r:
        latched = {c.topic for c in r.connections if c.ext.offered_qos_profiles[0].durability.name == "TRANSIENT_LOCAL"}
    assert {"/sim/episode", "/cameras/front/camera_info", "/cameras/wrist/pose"} <= latched
