"""`rvt-ros demo` (what `make demo` runs) launches the graph and writes a real contact sheet."""
import json
import subprocess
import sys

import numpy as np
from PIL import Image


def test_demo_writes_contact_sheet_of_one_frame_set(ros_env, tmp_path):
    out = tmp_path / "demo"
    result = subprocess.run(
        [sys.executable, "-m", "rvt_ros.cli", "demo", "--out", str(out), "--seed", "3"],
        env=ros_env, capture_output=True, text=True, timeout=240,
    )
    assert result.returncode == 0, result.stdout + result.stderr
    summary = json.loads((out / "summary.json").read_text())
    assert summary["episode"]["task"] == "stack_blocks" and summary["episode"]["seed"] == 3
    assert set(summary["cameras"]) == {"front", "left_shoulder", "right_shoulder", "wrist"}
    for cam in summary["cameras"].values():
        assert cam["shape"] == [128, 128, 3]
        assert cam["valid_depth_fraction"] > 0.5  # the table fills most of every view
    sheet = np.asarray(Image.open(out / "frame_set.png"))
    assert sheet.shape[0] > 400 and sheet.shape[1] > 1000
    assert sheet[..., :3].std() > 20  # a picture, not a blank page
