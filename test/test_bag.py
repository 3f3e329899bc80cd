"""Bag writing, episode splitting, salvage/repair and `rvt-ros bag info` on real files (no ROS graph)."""
from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from rosbags.highlevel import AnyReader

from rvt_ros.cli import main as cli
from rvt_ros.data import bag_tools
from rvt_ros.data.bag import EPISODE_KEY, BagError, BagWriter, find_bags, header, msg, open_reader, typestore
from rvt_ros.data.recording import EpisodeRecorder, RecorderConfig


def image(stamp_ns: int, rng, size=32):
    data = rng.integers(0, 16, size * size * 3).astype(np.uint8)
    return msg("sensor_msgs/msg/Image", header=header(stamp_ns, "front_optical_frame"), height=size, width=size,
               encoding="rgb8", is_bigendian=0, step=size * 3, data=data)


def episode_cdr(task="stack_blocks", variation=0, seed=0, start=0.0, success=False) -> bytes:
    ep = {"task": task, "variation": variation, "seed": seed, "description": f"{task} {seed}", "bodies": [],
          "success": success, "start_stamp": start, "stamp": start}
    return typestore().serialize_cdr(msg("std_msgs/msg/String", data=json.dumps(ep)), "std_msgs/msg/String")


def read_all(path: Path) -> dict[str, list]:
    out: dict[str, list] = {}
    with AnyReader([path], default_typestore=typestore()) as r:
        for c, t, raw in r.messages():
            out.setdefault(c.topic, []).append((t, r.deserialize(raw, c.msgtype), c))
    return out


@pytest.mark.parametrize("compression", ["storage", "message", "file", "none"])
def test_writer_round_trip_and_qos(tmp_path, compression):
    rng = np.random.default_rng(0)
    path = tmp_path / "bag"
    with BagWriter(path, compression, custom_data={EPISODE_KEY: json.dumps({"task": "t"})}) as bag:
        bag.add_topic("/cameras/front/camera_info", "sensor_msgs/msg/CameraInfo", latched=True)
        bag.write_msg("/cameras/front/camera_info", 5, msg("sensor_msgs/msg/CameraInfo", header=header(5), height=32, width=32,
                      distortion_model="plumb_bob", d=np.zeros(5), k=np.eye(3).ravel(), r=np.eye(3).ravel(), p=np.zeros(12),
                      binning_x=0, binning_y=0, roi=msg("sensor_msgs/msg/RegionOfInterest", x_offset=0, y_offset=0, height=0, width=0, do_rectify=False)))
        for i in range(20):
            bag.write_msg("/cameras/front/color/image_raw", 10 + i, image(10 + i, rng))
    msgs = read_all(path)
    assert len(msgs["/cameras/front/color/image_raw"]) == 20
    assert [t for t, _, _ in msgs["/cameras/front/color/image_raw"]] == list(range(10, 30))
    _, info, conn = msgs["/cameras/front/camera_info"][0]
    assert info.height == 32 and conn.msgtype == "sensor_msgs/msg/CameraInfo"
    assert conn.ext.offered_qos_profiles[0].durability.name == "TRANSIENT_LOCAL"
    assert bag_tools.bag_summary(path)["compression"] == compression


def test_compression_pays_on_images(tmp_path):
    rng = np.random.default_rng(1)
    sizes = {}
    for compression in ("none", "storage"):
        with BagWriter(tmp_path / compression, compression) as bag:
            for i in range(50):
                bag.write_msg("/img", i, image(i, rng, size=64))
        sizes[compression] = sum(f.stat().st_size for f in (tmp_path / compression).glob("*.mcap"))
    assert sizes["storage"] < 0.8 * sizes["none"], sizes


def test_unknown_type_and_topic_are_clear_errors(tmp_path):
    with BagWriter(tmp_path / "b") as bag:
        with pytest.raises(BagError, match="no_such_msgs/msg/Thing"):
            bag.add_topic("/x", "no_such_msgs/msg/Thing")
        with pytest.raises(BagError, match="/never_added"):
            bag.write("/never_added", 0, b"\x00\x01\x00\x00")


def test_recorder_splits_per_episode_and_repeats_latched(tmp_path):
    rec = EpisodeRecorder(RecorderConfig(out_dir=str(tmp_path)), log=lambda *_: None)
    rng = np.random.default_rng(2)
    ts = typestore()
    rec.add_topic("/sim/episode", "std_msgs/msg/String", latched=True)
    rec.add_topic("/cameras/front/pose", "geometry_msgs/msg/PoseStamped", latched=True)
    rec.add_topic("/img", "sensor_msgs/msg/Image")
    pose = msg("geometry_msgs/msg/PoseStamped", header=header(1), pose=msg("geometry_msgs/msg/Pose",
               position=msg("geometry_msgs/msg/Point", x=1.0, y=0.0, z=0.5), orientation=msg("geometry_msgs/msg/Quaternion", x=0.0, y=0.0, z=0.0, w=1.0)))
    rec.write("/cameras/front/pose", 1, ts.serialize_cdr(pose, "geometry_msgs/msg/PoseStamped"))  # before any episode: waits
    assert rec.status()["state"] == "waiting"
    rec.write("/sim/episode", 2, episode_cdr(seed=0))
    for i in range(5):
        rec.write("/img", 10 + i, ts.serialize_cdr(image(10 + i, rng), "sensor_msgs/msg/Image"))
    rec.write("/sim/episode", 20, episode_cdr(seed=0, success=True))  # same episode, success changed: same bag
    rec.write("/sim/episode", 30, episode_cdr(seed=1, start=3.0))  # a new episode: a new bag
    for i in range(3):
        rec.write("/img", 40 + i, ts.serialize_cdr(image(40 + i, rng), "sensor_msgs/msg/Image"))
    bags = rec.close()
    assert [Path(b).name for b in bags] == ["stack_blocks_v0_s0_t0.000", "stack_blocks_v0_s1_t3.000"]
    first, second = read_all(Path(bags[0])), read_all(Path(bags[1]))
    assert len(first["/img"]) == 5 and len(first["/sim/episode"]) == 2 and len(first["/cameras/front/pose"]) == 1
    assert len(second["/img"]) == 3 and len(second["/sim/episode"]) == 1
    # the camera pose travels with the second bag too (re-written at its start, header unchanged)
    (t, p, _), = second["/cameras/front/pose"]
    assert p.pose.position.x == 1.0 and t == 30
    assert json.loads(second["/sim/episode"][0][1].data)["seed"] == 1
    assert bag_tools.bag_summary(bags[1])["episode"]["seed"] == 1


def test_no_episode_records_one_bag(tmp_path):
    rec = EpisodeRecorder(RecorderConfig(out_dir=str(tmp_path), episode_wait_s=0.5), log=lambda *_: None)
    rec.add_topic("/img", "sensor_msgs/msg/Image")
    rng = np.random.default_rng(3)
    for i in range(10):  # 0.2 s apart: the bag opens once 0.5 s of messages waited
        rec.write("/img", i * 200_000_000, typestore().serialize_cdr(image(i, rng), "sensor_msgs/msg/Image"))
    assert rec.status()["state"] == "recording"
    bags = rec.close()
    assert len(bags) == 1 and Path(bags[0]).name.startswith("recording_")
    assert len(read_all(Path(bags[0]))["/img"]) == 10


def write_torn_bag(path: Path, n: int, compression="storage") -> list[int]:
    """A bag with n images flushed chunk by chunk, then 'killed': no close, no metadata.yaml."""
    rng = np.random.default_rng(4)
    bag = BagWriter(path, compression, custom_data={EPISODE_KEY: json.dumps({"task": "t", "variation": 0, "seed": 7})})
    bag.add_topic("/img", "sensor_msgs/msg/Image")
    flushed = []
    for i in range(n):
        bag.write_msg("/img", 1000 + i, image(i, rng, size=64))
        if i % 10 == 9:
            bag.flush()
            flushed.append(i)
    bag._writer.storage.bio.flush()  # noqa: SLF001 - what the OS has when the process dies
    return flushed


@pytest.mark.parametrize("compression", ["storage", "message"])
def test_repair_keeps_every_flushed_chunk(tmp_path, compression):
    path = tmp_path / "killed"
    flushed = write_torn_bag(path, 37, compression)
    assert not (path / "metadata.yaml").exists()
    with pytest.raises(BagError, match="bag repair"):
        open_reader(path)
    # tear the file mid-way through the open (never flushed) tail
    mcap = next(path.glob("*.mcap"))
    mcap.write_bytes(mcap.read_bytes() + b"\x06\xff\xff")
    assert cli(["bag", "repair", str(path)]) == 0
    msgs = read_all(path)
    stamps = [m.header.stamp.nanosec for _, m, _ in msgs["/img"]]
    assert stamps == list(range(flushed[-1] + 1)), "every message of a flushed chunk, in order"
    summary = bag_tools.bag_summary(path)
    assert summary["episode"]["seed"] == 7 and summary["compression"] == compression
    assert cli(["bag", "repair", str(path)]) == 0  # a readable bag is left alone


def test_repair_truncated_anywhere_never_crashes(tmp_path):
    src = tmp_path / "src"
    write_torn_bag(src, 30)
    data = next(src.glob("*.mcap")).read_bytes()
    for frac in (0.05, 0.3, 0.55, 0.9):
        path = tmp_path / f"cut{frac}"
        path.mkdir()
        (path / "cut.mcap").write_bytes(data[: int(len(data) * frac)])
        s = bag_tools.salvage_mcap(path / "cut.mcap")
        assert s.problem.startswith("torn")
        if not s.messages:
            with pytest.raises(BagError, match="no complete chunk"):
                bag_tools.repair_bag(path)
        else:
            bag_tools.repair_bag(path)
            assert len(read_all(path)["/img"]) == len(s.messages)


def test_bag_info_prints_topics_counts_and_episode(tmp_path, capsys):
    rec = EpisodeRecorder(RecorderConfig(out_dir=str(tmp_path / "bags")), log=lambda *_: None)
    rec.add_topic("/sim/episode", "std_msgs/msg/String", latched=True)
    rec.add_topic("/img", "sensor_msgs/msg/Image")
    rng = np.random.default_rng(5)
    rec.write("/sim/episode", 0, episode_cdr(seed=4))
    for i in range(7):
        rec.write("/img", 100_000_000 * (i + 1), typestore().serialize_cdr(image(i, rng), "sensor_msgs/msg/Image"))
    rec.close()
    (tmp_path / "bags" / "broken").mkdir()
    (tmp_path / "bags" / "broken" / "broken.mcap").write_bytes(b"\x89MCAP0\r\n\x01")
    assert len(find_bags(tmp_path / "bags")) == 2
    assert cli(["bag", "info", str(tmp_path / "bags")]) == 1  # one bag is unreadable: reported, not a crash
    out, err = capsys.readouterr()
    assert "/img" in out and " 7  sensor_msgs/msg/Image" in out
    assert "stack_blocks variation 0 seed 4" in out and "duration:    0.700 s" in out
    assert "broken" in err and "bag repair" in err


def test_bag_info_and_repair_take_several_bags_as_a_shell_glob_gives_them(tmp_path, capsys):
    rng = np.random.default_rng(6)
    for seed in (1, 2):
        rec = EpisodeRecorder(RecorderConfig(out_dir=str(tmp_path / "bags")), log=lambda *_: None)
        rec.add_topic("/sim/episode", "std_msgs/msg/String", latched=True)
        rec.add_topic("/img", "sensor_msgs/msg/Image")
        rec.write("/sim/episode", 0, episode_cdr(seed=seed))
        for i in range(3 + seed):
            rec.write("/img", 100_000_000 * (i + 1), typestore().serialize_cdr(image(i, rng), "sensor_msgs/msg/Image"))
        rec.close()
    bags = [str(b) for b in sorted((tmp_path / "bags").iterdir())]  # what `bags/*` expands to
    assert len(bags) == 2
    assert cli(["bag", "info", *bags]) == 0
    out = capsys.readouterr().out
    assert out.count("bag:         ") == 2 and "seed 1" in out and "seed 2" in out
    assert "total: 2 bag(s) readable, 0 not; 11 messages" in out and "2 episode(s)" in out
    assert cli(["bag", "info", bags[0], bags[0], str(tmp_path / "bags")]) == 0  # each bag once
    assert capsys.readouterr().out.count("bag:         ") == 2
    assert cli(["bag", "info", bags[0], str(tmp_path / "missing")]) == 1
    assert "no such bag or folder" in capsys.readouterr().err
    assert cli(["bag", "repair", *bags]) == 0
    assert capsys.readouterr().out.count("bag is readable") == 2


def test_episode_names_parse_back():
    from rvt_ros.data.recording import episode_name, parse_episode_name

    name = episode_name({"task": "open_drawer", "variation": 2, "seed": 100007, "start_stamp": 12.3456})
    assert name == "open_drawer_v2_s100007_t12.346"
    assert parse_episode_name(name) == parse_episode_name(name + "_2") == ("open_drawer", 2, 100007)
    assert parse_episode_name("put_item_in_drawer_v0_s3_t0.000") == ("put_item_in_drawer", 0, 3)
    assert parse_episode_name("my_recording") is None
