"""`colcon build` of the repository in a fresh workspace, then a node run from the install space the
way `ros2 run rvt_ros sim_node` runs it (ament index -> <prefix>/lib/rvt_ros/sim_node)."""
from __future__ import annotations

import os
import shutil
import signal
import subprocess
import sys
from pathlib import Path

import pytest
from conftest import REPO, wait_for

# What a source checkout has that a clean clone would not.
IGNORE = shutil.ignore_patterns(
    ".venv", ".git", "build", "install", "log", "*.egg-info", "__pycache__", ".pytest_cache", "demo_output", "bench_output"
)

# Find the executable as `ros2 run` does: the package prefix from the ament index, then lib/<package>/.
ROS2_RUN_LOOKUP = """
import rvt_ros
from ament_index_python.packages import get_package_prefix, get_package_share_directory
print(get_package_prefix("rvt_ros"))
print(get_package_share_directory("rvt_ros"))
print(rvt_ros.__file__)
"""


def copy_source_tree(dest: Path) -> None:
    """Copy what a clone would have (plus work not yet committed), never build outputs or .gitignored data."""
    listed = subprocess.run(
        ["git", "ls-files", "--cached", "--others", "--exclude-standard", "-z"], cwd=REPO, capture_output=True
    )
    if listed.returncode != 0:  # not a git checkout (e.g. an unpacked release)
        shutil.copytree(REPO, dest, ignore=IGNORE)
        return
    for rel in filter(None, listed.stdout.decode().split("\0")):
        src = REPO / rel
        if src.is_file():
            (dest / rel).parent.mkdir(parents=True, exist_ok=True)
            shutil.copy2(src, dest / rel)


def in_workspace(ws: Path, command: str, env: dict, **kw):
    """Run `command` in bash after sourcing the workspace's install/local_setup.bash."""
    return subprocess.run(
        ["bash", "-c", f"source install/local_setup.bash && {command}"], cwd=ws, env=env, text=True, **kw
    )


pytestmark = [pytest.mark.slow, pytest.mark.ci]


@pytest.fixture(scope="module")
def colcon_ws(tmp_path_factory):
    """A fresh workspace with the repository in src/, built by colcon from the venv. -> (ws, env)"""
    root = tmp_path_factory.mktemp("colcon")
    ws = root / "ws"
    copy_source_tree(ws / "src" / "rvt_ros")
    env = dict(os.environ)
    env["PATH"] = f"{Path(sys.executable).parent}{os.pathsep}{env.get('PATH', '')}"  # colcon and python of the venv
    env["COLCON_HOME"] = str(root / "colcon_home")  # no user defaults
    build = subprocess.run(
        ["colcon", "build", "--base-paths", "src", "--event-handlers", "console_direct-"],
        cwd=ws, env=env, capture_output=True, text=True, timeout=300,
    )  # fmt: skip
    assert build.returncode == 0, build.stdout + build.stderr
    assert "Summary: 1 package finished" in build.stdout
    return ws, {"PATH": env["PATH"]}


def start_from_install(ws: Path, env: dict, executable: str, args: str, log_path: Path) -> subprocess.Popen:
    """Start an installed executable as `ros2 run rvt_ros <executable>` would: found via the ament index."""
    find = f"$({sys.executable} -c 'from ament_index_python.packages import get_package_prefix as p; print(p(\"rvt_ros\"))')"
    return subprocess.Popen(
        ["bash", "-c", f'source install/local_setup.bash && exec "{find}/lib/rvt_ros/{executable}" {args}'],
        cwd=ws, env=env, stdout=open(log_path, "w"), stderr=subprocess.STDOUT, start_new_session=True,
    )  # fmt: skip


def stop(proc: subprocess.Popen) -> int:
    if proc.poll() is None:
        os.killpg(proc.pid, signal.SIGINT)
    try:
        return proc.wait(timeout=30)
    except subprocess.TimeoutExpired:
        os.killpg(proc.pid, signal.SIGKILL)
        return proc.wait()


def test_colcon_installs_scripts_data_and_the_ament_index_entry(colcon_ws):
    ws, extra = colcon_ws
    env = dict(os.environ, **extra)
    install = ws / "install" / "rvt_ros"
    for script in ("sim_node", "camera_node", "rvt-ros"):
        assert os.access(install / "lib" / "rvt_ros" / script, os.X_OK), f"no executable lib/rvt_ros/{script}"
    assert (install / "share" / "rvt_ros" / "package.xml").is_file()
    assert (install / "share" / "ament_index" / "resource_index" / "packages" / "rvt_ros").is_file()
    schemas = sorted(p.name for p in (REPO / "msg_schemas").glob("*.json"))
    assert sorted(p.name for p in (install / "share" / "rvt_ros" / "msg_schemas").glob("*.json")) == schemas

    lookup = in_workspace(ws, f"{sys.executable} -c '{ROS2_RUN_LOOKUP}'", env, capture_output=True, timeout=60)
    assert lookup.returncode == 0, lookup.stderr
    prefix, share, module = lookup.stdout.split()
    assert Path(prefix) == install and Path(share) == install / "share" / "rvt_ros"
    site = install / "lib" / f"python{sys.version_info.major}.{sys.version_info.minor}" / "site-packages"
    assert Path(module).is_relative_to(site), "the workspace's rvt_ros must shadow the editable one"
    assert (Path(module).parent / "config" / "fastdds.xml").is_file()
    assert (Path(module).parent / "profiles" / "sim_cameras.yaml").is_file()
    # evaluation's wordings and ungroundable commands travel with the package
    assert (Path(module).parent / "learning" / "evaluate" / "held_out_wordings" / "turn_tap.yaml").is_file()
    assert (Path(module).parent / "learning" / "evaluate" / "ungroundable.yaml").is_file()
    # the shipped checkpoint is installed, and the installed package finds it there
    shipped = install / "share" / "rvt_ros" / "checkpoints" / "rvt_suite_cpu"
    assert (shipped / "model.safetensors").is_file() and (shipped / "README.md").is_file()
    found = in_workspace(ws, f"{sys.executable} -c 'from rvt_ros.policy.shipped import default_checkpoint; print(*default_checkpoint(), sep=\"|\")'",
                         {k: v for k, v in env.items() if k != "RVT_ROS_CHECKPOINT"}, capture_output=True, timeout=60)
    assert found.returncode == 0, found.stderr
    assert found.stdout.strip() == f"{shipped}|installed with the package"


def test_camera_node_from_install_answers_the_installed_tool(colcon_ws, ros_env, tmp_path):
    ws, extra = colcon_ws
    env = dict(ros_env, **extra)
    node = start_from_install(ws, env, "camera_node", "--ros-args -p rate_hz:=2.0", tmp_path / "camera_node.log")
    try:
        # The installed `rvt-ros` asks the installed camera_node through its parameter service.
        out = in_workspace(ws, "install/rvt_ros/lib/rvt_ros/rvt-ros param camera_node rate_hz --timeout 60", env,
                           capture_output=True, timeout=120)  # fmt: skip
        assert out.returncode == 0, out.stderr + (tmp_path / "camera_node.log").read_text()
        assert out.stdout.strip() == "/camera_node rate_hz = 2.0 (double)"
        assert node.poll() is None
    finally:
        code = stop(node)
    assert code == 0, (tmp_path / "camera_node.log").read_text()


def test_sim_node_from_install_publishes_clock(colcon_ws, ros_env, ros_client, tmp_path):
    from rosgraph_msgs.msg import Clock

    from rvt_ros.ros.qos import RELIABLE

    ws, extra = colcon_ws
    env = dict(ros_env, **extra)
    clocks = []
    ros_client.create_subscription(Clock, "/clock", lambda m: clocks.append(m.clock.sec + m.clock.nanosec * 1e-9), RELIABLE)
    log = tmp_path / "sim_node.log"
    node = start_from_install(ws, env, "sim_node", "--ros-args -p seed:=1", log)
    try:
        wait_for(lambda: len(clocks) >= 10 or node.poll() is not None, 90, what="/clock from the colcon-installed sim_node")
        assert node.poll() is None, log.read_text()
        assert clocks[-1] > clocks[0] >= 0.0  # sim time advances
    finally:
        code = stop(node)
    assert code == 0, log.read_text()
