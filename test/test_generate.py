"""`rvt-ros generate`: expert episodes through EpisodeRunner over SimEnv, one bag per success, read
back by BagDataset like a live recording; failures counted, never written."""
from __future__ import annotations

import json

import numpy as np
import pytest

from rvt_ros.benchmarks.probes import paired_scenes
from rvt_ros.data import messages as M
from rvt_ros.data.bag import BagWriter, open_reader, typestore
from rvt_ros.data.dataset import BagDataset, DatasetConfig
from rvt_ros.data.episode_bag import StateSerializer
from rvt_ros.learning import generate as G

CAMERAS = ("front", "wrist")


@pytest.fixture(scope="module")
def generated(tmp_path_factory):
    out = tmp_path_factory.mktemp("gen") / "bags"
    report = out.parent / "report.json"
    rc = G.main(["--task", "stack_blocks", "--episodes", "2", "--out", str(out), "--variations", "0", "--seeds", "0",
                 "--cameras", *CAMERAS, "--size", "64", "--capture-every", "60", "--report", str(report), "--no-progress"])
    return out, rc, json.loads(report.read_text())


def test_two_demonstrations_read_back_as_keyframe_samples(generated, tmp_path):
    out, rc, summary = generated
    assert rc == 0 and summary["complete"] and summary["written"] == 2 and summary["failed"] == 0
    bags = sorted(p for p in out.iterdir() if p.is_dir())
    assert [b.name.split("_t")[0] for b in bags] == ["stack_blocks_v0_s0", "stack_blocks_v0_s1"]
    assert sorted(summary["bags"]) == [str(b) for b in bags]
    assert not list(out.glob(".*partial*"))
    # sizes are reported, and they are the folders' sizes
    assert summary["mb_per_demo"] == pytest.approx(np.mean([G.folder_mb(b) for b in bags]), rel=1e-6)
    assert 0.05 < summary["mb_per_demo"] < 5.0
    assert summary["tasks"][0]["seeds"] == [0, 1] and summary["demos_per_s"] > 0
    ds = BagDataset([out], DatasetConfig(cameras=CAMERAS), log=lambda *_: None)
    assert not ds.skipped and len(ds.bags) == 2
    for b, bag in enumerate(ds.bags):
        with open_reader(bag) as r:
            actions = [json.loads(r.deserialize(raw, c.msgtype).data)
                       for c, _, raw in r.messages(connections=[c for c in r.connections if c.topic == "/rvt/action"])]
            counts = {c.topic: c.msgcount for c in r.connections}
        assert len(actions) >= 6  # stack 2 blocks: approach, grasp, lift, ... place
        samples = ds.episode_samples(b)
        assert len(samples) == len(actions)  # every keyframe has its frame set at observation_stamp
        assert [s.source for s in samples] == ["action"] * len(actions)
        for k, (s, a) in enumerate(zip(samples, actions)):
            assert s.step == k == a["step"] and a["source"] == "expert"
            assert s.observation_stamp == pytest.approx(a["observation_stamp"], abs=1e-9)
            np.testing.assert_allclose(s.position, a["position"], atol=1e-6)
            assert len(s.points) > 50 and s.command == "stack 2 red blocks"
        assert ds.episodes[b]["task"] == "stack_blocks" and ds.episodes[b]["seed"] == b
        # state at the sim_node rate, frame sets at decisions plus every 60 control steps (0.5 s)
        duration_s = (r_last := max(s.observation_stamp for s in samples)) - ds.episodes[b]["start_stamp"]
        assert counts["/joint_states"] > 100 * duration_s
        assert counts["/cameras/wrist/depth/image_raw"] > len(actions) + duration_s
        assert counts["/sim/episode"] == 2 and counts["/rvt/command"] == 1 and r_last > 0


def test_bags_carry_the_live_recordings_topics_and_types(generated):
    from rvt_ros.data.bag_tools import bag_summary

    out, _, _ = generated
    bag = next(p for p in sorted(out.iterdir()) if p.is_dir())
    s = bag_summary(bag)
    expected = dict(M.STANDARD_TOPICS)
    for c in CAMERAS:
        expected.update(M.camera_topics(c))
    assert {t: v["type"] for t, v in s["topics"].items()} == {t: typ for t, (typ, _) in expected.items()}
    assert s["episode"]["task"] == "stack_blocks" and s["episode"]["seed"] == 0
    with open_reader(bag) as r:
        conns = {c.topic: c for c in r.connections}
        latched = {t for t, c in conns.items() if any(getattr(q.durability, "name", "") == "TRANSIENT_LOCAL"
                                                      for q in c.ext.offered_qos_profiles)}
        assert {t for t, (_, lat) in expected.items() if lat} == latched
        episodes = [json.loads(r.deserialize(raw, c.msgtype).data) for c, _, raw in r.messages(connections=[conns["/sim/episode"]])]
    assert [e["success"] for e in episodes] == [False, True]
    meta = (bag / "metadata.yaml").read_text()
    assert G.GENERATOR_KEY in meta and "rvt_ros.episode" in meta


def test_rerun_keeps_existing_bags(generated):
    out, _, _ = generated
    before = sorted(p.name for p in out.iterdir() if p.is_dir())
    summary = G.generate(G.GenerateConfig(tasks=["stack_blocks"], episodes=2, out=str(out), variations=[0], cameras=CAMERAS,
                                          size=64), progress=False)
    assert summary["complete"] and summary["attempts"] == 0 and summary["tasks"][0]["existing"] == 2
    assert sorted(p.name for p in out.iterdir() if p.is_dir()) == before


def test_failed_attempts_are_counted_and_not_written(tmp_path):
    out = tmp_path / "bags"
    # a forced executor failure: no action can finish in 50 ms of sim time
    cfg = G.GenerateConfig(tasks=["stack_blocks"], episodes=1, out=str(out), seed_start=5, max_attempts=2, cameras=("front",),
                           size=32, action_timeout_s=0.05)
    summary = G.generate(cfg, progress=False)
    assert summary["attempts"] == 2 and summary["failed"] == 2 and summary["written"] == 0 and not summary["complete"]
    assert [a["seed"] for a in summary["failed_attempts"]] == [5, 6]
    assert all("longer than 0.05 s" in a["reason"] for a in summary["failed_attempts"])
    assert list(summary["failures_by_reason"].values()) == [2]
    assert list(out.iterdir()) == []  # nothing written, no partial folder either


def test_cli_refuses_an_impossible_variation(tmp_path, capsys):
    with pytest.raises(SystemExit) as e:
        G.main(["--task", "stack_blocks", "--episodes", "1", "--out", str(tmp_path / "x"), "--variations", "999"])
    assert e.value.code == 2 and "variation 999" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        G.main(["--task", "stack_blocks", "--episodes", "1", "--out", str(tmp_path / "x"), "--seeds", "5:3"])
    assert not (tmp_path / "x").exists()


def test_an_unbuildable_scene_is_a_counted_failure(tmp_path):
    from rvt_ros.episode.sim_env import SimEnv, SimEnvConfig

    cfg = G.GenerateConfig(tasks=["stack_blocks"], episodes=1, out=str(tmp_path), cameras=("front",), size=32)
    env = SimEnv("stack_blocks", 0, 0, SimEnvConfig(cameras=("front",), width=32, height=32))
    try:
        cfg.variations = [10 ** 6]  # past the config check: the scene itself refuses
        att = G.run_attempt(env, cfg, "stack_blocks", 3)
    finally:
        env.close()
    assert not att.ok and att.reason.startswith("scene:") and att.bag is None and list(tmp_path.iterdir()) == []


@pytest.mark.parametrize("task", ["stack_blocks", "open_drawer"])
def test_fast_state_messages_equal_the_reference_serialization(task, tmp_path):
    """StateSerializer's patched templates are byte-identical to rvt_ros.data.messages' messages."""
    from rvt_ros.sim.world import World

    world = World(task, 0, 1)
    ser = StateSerializer()
    try:
        for k in range(3):
            world.step(37)
            snap = world.snapshot()
            t_ns = int(round(snap.time_s * 1e9)) + k
            fast = dict(ser.serialize(snap, t_ns))
            bag = BagWriter(tmp_path / f"b{k}", compression="none")
            M.write_state(bag, snap, t_ns)
            bag.close()
            with open_reader(tmp_path / f"b{k}") as r:
                ref = {c.topic: bytes(raw) for c, _, raw in r.messages()}
            assert set(fast) == set(ref)
            for topic in ref:
                assert fast[topic] == ref[topic], topic
            js = typestore().deserialize_cdr(fast["/joint_states"], "sensor_msgs/msg/JointState")
            np.testing.assert_array_equal(js.position, snap.joint_position)
    finally:
        world.close()
    if task == "open_drawer":
        assert len(snap.object_joint_names) > 0


@pytest.mark.slow
@pytest.mark.timeout(900)
def test_parallel_workers_keep_the_first_successful_seeds(tmp_path):
    out = tmp_path / "bags"
    cfg = G.GenerateConfig(tasks=["stack_blocks"], episodes=2, out=str(out), variations=[0], seed_start=20, cameras=("front",),
                           size=32, workers=2)
    summary = G.generate(cfg, progress=False)
    assert summary["complete"] and summary["written"] == 2 and summary["attempts"] == 2
    assert sorted(p.name.split("_t")[0] for p in out.iterdir() if p.is_dir()) == ["stack_blocks_v0_s20", "stack_blocks_v0_s21"]
    ds = BagDataset([out], DatasetConfig(cameras=("front",)), log=lambda *_: None)
    assert len(ds.bags) == 2 and not ds.skipped and len(ds) >= 12


def test_paired_scenes_show_one_scene_under_every_command(tmp_path):
    """rvt_ros.benchmarks.probes.paired_scenes: the variations of a seed start from the same point cloud and go
    to different drawers; plain generate gives each variation its own layout."""
    paired = paired_scenes
    out = tmp_path / "paired"
    summaries = paired.main(["--task", "open_drawer", "--seeds", "0:1", "--out", str(out), "--cameras", "front", "--size", "64",
                             "--no-progress"])
    assert [s["tasks"][0]["bags"] for s in summaries] == [1, 1, 1]
    ds = BagDataset([out / f"v{v}" for v in range(3)], DatasetConfig(cameras=("front",)), log=lambda *_: None)
    starts = [i for i in range(len(ds)) if ds[i].step == 0]
    first = [ds[i] for i in starts]
    assert sorted(ds.episodes[ds.bag_of(i)]["variation"] for i in starts) == [0, 1, 2]
    assert len({s.command for s in first}) == 3
    for s in first[1:]:
        np.testing.assert_array_equal(s.points, first[0].points)
        assert np.linalg.norm(s.position - first[0].position) > 0.1  # drawer handles are 13 cm apart
    plain = tmp_path / "plain"
    G.main(["--task", "open_drawer", "--episodes", "1", "--out", str(plain), "--variations", "1", "--seeds", "0",
            "--cameras", "front", "--size", "64", "--no-progress"])
    other = BagDataset([plain], DatasetConfig(cameras=("front",)), log=lambda *_: None)[0]
    assert other.points.shape != first[0].points.shape or not np.array_equal(other.points, first[0].points)


def test_a_recovery_demonstration_misses_then_recovers_and_its_misses_are_no_samples(tmp_path, capsys):
    out = tmp_path / "bags"
    # seed 1016: three plans with a turned run-up, each pushing the block off the target, then the expert's
    rc = G.main(["--task", "slide_block_to_target", "--episodes", "1", "--seeds", "1016:1017", "--recovery", "--out", str(out),
                 "--cameras", *CAMERAS, "--size", "64", "--report", str(tmp_path / "r.json"), "--no-progress"])
    assert rc == 0
    ds = BagDataset([out], DatasetConfig(cameras=CAMERAS), log=lambda *_: None)
    (bag,) = ds.bags
    with open_reader(bag) as r:
        actions = [json.loads(r.deserialize(raw, c.msgtype).data)
                   for c, _, raw in r.messages(connections=[c for c in r.connections if c.topic == "/rvt/action"])]
    perturbed = [bool(a.get("perturbed")) for a in actions]
    # each plan: the stop over the target, the turned run-up (2 keyframes), the push, the retreat
    assert perturbed == [False, True, True, False, False] * 3 + [False] * (len(actions) - 15)
    assert all("turned" in a["name"] for a, p in zip(actions, perturbed) if p)
    samples = ds.episode_samples(0)
    kept = [k for k, p in enumerate(perturbed) if not p]
    assert [s.step for s in samples] == kept  # the misses are executed and counted, not learned
    for s in samples:
        np.testing.assert_allclose(s.position, actions[s.step]["position"], atol=1e-6)
    # the push after a miss: its proprio is that of its step, after the gripper state the miss left
    from rvt_ros.policy.proprio import step_feature

    push = samples[1]
    assert push.step == 3 and push.proprio[0] == float(actions[2]["gripper_open"])
    assert push.proprio[3] == pytest.approx(step_feature(3, DatasetConfig().max_steps))
    # a task without a perturbed expert is refused before anything runs
    with pytest.raises(SystemExit) as e:
        G.main(["--task", "stack_blocks", "--episodes", "1", "--recovery", "--out", str(tmp_path / "x")])
    assert e.value.code == 2 and "no perturbed expert" in capsys.readouterr().err and not (tmp_path / "x").exists()
