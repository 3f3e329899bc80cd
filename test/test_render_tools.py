"""`rvt-ros bench render` and `rvt-ros views` (PNG from a bag; the live path is in test_fusion_node)."""
from __future__ import annotations

import json
import subprocess
import sys

import imageio.v3 as iio
import numpy as np
import torch
from fusion_scenes import TABLE, Box, camera_frames

from rvt_ros.core.workspace import Workspace
from rvt_ros.perception.fusion import fuse
from rvt_ros.perception.render import OrthoRenderer, stack_views
from rvt_ros.ros.views_tool import views_from_bag, write_png

WS = Workspace.sim_table()
RED = Box((0.6, 0.1, 0.025), (0.025, 0.025, 0.025), (230, 20, 20))


def scene_views(size=48):
    cloud = fuse(camera_frames([TABLE, RED], size=64), WS)
    return OrthoRenderer(WS, image_size=size).render(torch.from_numpy(cloud.points), torch.from_numpy(cloud.colors))


def test_write_png_shows_rgb_and_depth(tmp_path):
    path = write_png(scene_views(), tmp_path / "v.png", title="test")
    img = iio.imread(path)
    assert img.ndim == 3 and img.shape[0] > 300 and img.shape[1] > 800
    assert (np.abs(img[..., 0].astype(int) - img[..., 1]) > 150).any()  # the red block is in there


def write_views_bag(path, views_list, stamps):
    from rosbags.rosbag2 import StoragePlugin, Writer
    from rosbags.typesys import Stores, get_typestore

    ts = get_typestore(Stores.ROS2_JAZZY)
    Image = ts.types["sensor_msgs/msg/Image"]
    Header = ts.types["std_msgs/msg/Header"]
    Time = ts.types["builtin_interfaces/msg/Time"]
    with Writer(path, version=9, storage_plugin=StoragePlugin.MCAP) as w:
        conn = w.add_connection("/rvt/virtual_views", Image.__msgtype__, typestore=ts)
        for views, t in zip(views_list, stamps):
            a = stack_views(views)
            msg = Image(
                header=Header(stamp=Time(sec=int(t), nanosec=int(round((t % 1) * 1e9))), frame_id="panda_link0"),
                height=a.shape[0], width=a.shape[1], encoding="32FC7", is_bigendian=0, step=a.shape[1] * 28,
                data=np.frombuffer(a.tobytes(), np.uint8),
            )
            w.write(conn, int(t * 1e9), ts.serialize_cdr(msg, Image.__msgtype__))


def test_views_from_bag_and_cli(tmp_path):
    views = scene_views(32)
    blank = torch.zeros_like(views)
    bag = tmp_path / "bag"
    write_views_bag(bag, [blank, views], [1.5, 2.25])
    image, stamp = views_from_bag(bag)
    assert stamp == 2.25 and np.array_equal(image, stack_views(views))
    image0, stamp0 = views_from_bag(bag, index=0)
    assert stamp0 == 1.5 and not image0.any()
    out = tmp_path / "bag.png"
    res = subprocess.run([sys.executable, "-m", "rvt_ros.cli", "views", "--bag", str(bag), "--out", str(out)], capture_output=True, text=True, timeout=120)
    assert res.returncode == 0, res.stderr
    assert out.is_file() and iio.imread(out).shape[0] > 300
    res = subprocess.run([sys.executable, "-m", "rvt_ros.cli", "views", "--bag", str(bag), "--topic", "/nope", "--out", str(out)], capture_output=True, text=True, timeout=120)
    assert res.returncode == 1 and "no topic /nope" in res.stderr


def test_bench_render_writes_json(tmp_path):
    res = subprocess.run(
        [sys.executable, "-m", "rvt_ros.cli", "bench", "render", "--out", str(tmp_path), "--repeats", "2", "--threads", "1", "--image-size", "64"],
        capture_output=True, text=True, timeout=300,
    )
    assert res.returncode == 0, res.stderr
    data = json.loads((tmp_path / "render.json").read_text())
    cases = {r["case"] for r in data["rows"]}
    assert {"fuse 4x128x128", "render 5x64", "fuse + render"} <= cases
    assert data["pixels"] == 4 * 128 * 128 and 0 < data["points_in_workspace"] < data["pixels"]
    assert all(r["median_ms"] > 0 for r in data["rows"])
    assert "| render 5x64 |" in res.stdout
