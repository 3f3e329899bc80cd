"""The layers of docs/architecture.md hold: import-linter checks the contracts in .importlinter
(every import, at the top of a module or inside a function), and a violation does fail it. The
moved modules' old paths still serve the public API names."""
from __future__ import annotations

import shutil
import subprocess
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]


def lint_imports(root: Path) -> subprocess.CompletedProcess:
    """`lint-imports` on the rvt_ros package under `root`, with the repository's contracts."""
    exe = Path(sys.executable).with_name("lint-imports")
    return subprocess.run([str(exe), "--config", str(REPO / ".importlinter"), "--no-cache"], cwd=root,
                          capture_output=True, text=True, timeout=300, env={"PATH": "/usr/bin:/bin", "PYTHONPATH": str(root)})


def test_imports_follow_the_layers():
    out = lint_imports(REPO)
    assert out.returncode == 0, out.stdout + out.stderr
    assert "3 kept, 0 broken" in out.stdout


def test_an_upward_import_breaks_the_contract(tmp_path):
    shutil.copytree(REPO / "rvt_ros", tmp_path / "rvt_ros", ignore=shutil.ignore_patterns("__pycache__"))
    franka = tmp_path / "rvt_ros" / "core" / "franka.py"
    franka.write_text(franka.read_text() + "\n\ndef _late():\n    from rvt_ros.ros import tools  # noqa: F401\n")
    out = lint_imports(tmp_path)
    assert out.returncode != 0
    assert "rvt_ros.core.franka -> rvt_ros.ros.tools" in out.stdout, out.stdout
    assert "rvt_ros layers import only downwards BROKEN" in out.stdout  # an upward import
    assert "only the ROS layer imports rclpy BROKEN" in out.stdout  # and rclpy, through it, below the ROS layer


def test_moved_modules_keep_their_old_paths():
    from rvt_ros import schemas
    from rvt_ros.control import franka as old_franka
    from rvt_ros.core import franka, workspace
    from rvt_ros.core import schemas as core_schemas
    from rvt_ros.perception import OrthoRenderer, Workspace
    from rvt_ros.perception import workspace as old_workspace

    assert old_franka.Q_READY is franka.Q_READY and old_franka.within_limits is franka.within_limits
    assert Workspace is workspace.Workspace is old_workspace.Workspace and old_workspace.VIEWS is workspace.VIEWS
    assert schemas.parse is core_schemas.parse and schemas.SchemaError is core_schemas.SchemaError
    assert OrthoRenderer.__module__ == "rvt_ros.perception.render"
