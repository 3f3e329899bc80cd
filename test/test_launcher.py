"""The launcher: profiles and overrides (no processes), then real launches of sim_node + camera_node:
respawn, use_sim_time, and a SIGTERM that leaves no process and no Fast DDS shared-memory file."""
from __future__ import annotations

import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest
import yaml
from conftest import REPO, wait_for

from rvt_ros.ros import launcher as launcher_mod
from rvt_ros.ros import tools
from rvt_ros.ros.launcher import Launcher, Profile, fastdds_shm_files, fastdds_shm_owners, parse_override, shipped_profiles

ONE_CAMERA = ["camera_node.cameras:=[front]"]  # one camera renders cheaply on a loaded machine


# ------------------------------------------------------------------------------- helpers (real /proc)
def group_members(pgids) -> list[int]:
    """Pids of live (non-zombie) processes whose process group is one of `pgids`."""
    members = []
    for entry in Path("/proc").iterdir():
        if not entry.name.isdigit():
            continue
        try:
            stat = (entry / "stat").read_text()
        except OSError:
            continue
        fields = stat[stat.rindex(")") + 2 :].split()  # after "pid (comm) "
        state, pgrp = fields[0], int(fields[2])
        if pgrp in pgids and state != "Z":
            members.append(int(entry.name))
    return members


def stale_files(bases) -> list[str]:
    """Files of these Fast DDS objects that still exist but that no live process holds."""
    owners = fastdds_shm_owners()
    left = []
    for base in bases:
        files = [f for f in fastdds_shm_files(base) if f.exists()]
        if files and not owners.get(base):  # absent _el, or _el unlocked: nobody uses it
            left += [f.name for f in files]
    return left


class LaunchProcess:
    """`python -m rvt_ros.cli launch ...` as a real child, with its stdout collected line by line."""

    def __init__(self, args, env):
        self.proc = subprocess.Popen(
            [sys.executable, "-m", "rvt_ros.cli", "launch", *args],
            env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, start_new_session=True,
        )  # fmt: skip
        self.lines: list[str] = []
        self._reader = threading.Thread(target=self._read, daemon=True)
        self._reader.start()

    def _read(self):
        for line in self.proc.stdout:
            self.lines.append(line.rstrip("\n"))

    def pids(self, verb: str, node: str) -> list[int]:
        """Pids from the launcher's `[launch] <verb> <node> pid N ...` lines."""
        out = []
        for line in list(self.lines):
            words = line.split()
            if words[:3] == ["[launch]", verb, node] and words[3] == "pid":
                out.append(int(words[4]))
        return out

    def text(self) -> str:
        return "\n".join(self.lines)

    def kill(self):
        if self.proc.poll() is None:
            os.killpg(self.proc.pid, signal.SIGKILL)
            self.proc.wait()


# ------------------------------------------------------------------------------------- no processes
def test_shipped_sim_cameras_profile_and_overrides(tmp_path):
    assert "sim_cameras" in shipped_profiles()
    profile = Profile.load("sim_cameras")
    assert [n.name for n in profile.nodes] == ["sim_node", "camera_node"]
    assert all(n.respawn for n in profile.nodes)
    profile.apply_overrides(["sim_node.task:=stack_blocks", "sim_node.seed:=3", "camera_node.cameras:=[front, wrist]"])
    sim, cam = profile.node("sim_node"), profile.node("camera_node")
    assert sim.parameters["seed"] == 3 and sim.parameters["task"] == "stack_blocks"
    assert cam.parameters["cameras"] == ["front", "wrist"]
    # sim_node publishes /clock: it runs on wall time, everyone else on sim time.
    assert "use_sim_time" not in profile.node_parameters(sim)
    assert profile.node_parameters(cam)["use_sim_time"] is True

    launch = Launcher(profile, log_dir=tmp_path)
    command = launch.command("camera_node")
    assert command[:3] == [sys.executable, "-m", "rvt_ros.ros.nodes.camera_node"]
    assert command[3:7] == ["--ros-args", "-r", "__node:=camera_node", "--params-file"]
    params = yaml.safe_load(Path(command[7]).read_text())["/**"]["ros__parameters"]
    assert params["use_sim_time"] is True and params["cameras"] == ["front", "wrist"] and params["rate_hz"] == 5.0


def test_profile_errors_are_clear(tmp_path):
    with pytest.raises(ValueError, match="sim_cameras"):  # the message lists what is shipped
        Profile.load("no_such_profile")
    with pytest.raises(ValueError, match="NODE.PARAM:=VALUE"):
        parse_override("sim_node.task=stack_blocks")
    with pytest.raises(KeyError, match="nosuch_node"):
        Profile.load("sim_cameras").apply_overrides(["nosuch_node.x:=1"])
    with pytest.raises(ValueError, match="unknown keys.*respwan"):
        Profile.from_dict({"nodes": [{"name": "sim_node", "respwan": True}]}, name="t")
    with pytest.raises(ValueError, match="duplicate"):
        Profile.from_dict({"nodes": ["sim_node", "sim_node"]}, name="t")
    with pytest.raises(ValueError, match="no module rvt_ros.ros.nodes.warp_node"):
        Launcher({"nodes": ["warp_node"]})
    path = tmp_path / "mine.yaml"
    path.write_text("use_sim_time: false\nnodes:\n  - name: cam\n    executable: camera_node\n")
    mine = Profile.load(str(path))
    assert mine.name == "mine" and mine.node("cam").module == "rvt_ros.ros.nodes.camera_node"
    assert "use_sim_time" not in mine.node_parameters(mine.node("cam"))
    # The CLI reports the same errors as usage errors, without a traceback.
    out = subprocess.run([sys.executable, "-m", "rvt_ros.cli", "launch", "no_such_profile"], capture_output=True, text=True)
    assert out.returncode == 2 and "no profile 'no_such_profile'" in out.stderr and "Traceback" not in out.stderr


def test_every_shipped_profile_names_real_nodes():
    for name in shipped_profiles():
        try:
            Launcher(name)  # raises when a node's module does not exist, or its environment is not installed
        except ValueError as e:
            uses_environment = any(n.environment for n in Profile.load(name).nodes)
            if not (uses_environment and "make install-" in str(e) and not os.environ.get("CI")):
                raise


# ---------------------------------------------------------------------------------- real processes
def test_respawn_and_use_sim_time(ros_env, tmp_path, capsys):
    profile = {
        "nodes": [
            {"name": "sim_node", "respawn": True, "respawn_delay": 0.2},
            {"name": "camera_node", "parameters": {"cameras": ["front"]}, "respawn": False},
        ]
    }
    with Launcher(profile, log_dir=tmp_path, output="log") as launch:
        assert launch.domain_id == int(ros_env["ROS_DOMAIN_ID"]) and not launch.domain_claimed
        sim_pid, cam_pid = launch.pid("sim_node"), launch.pid("camera_node")
        assert sim_pid and cam_pid and sim_pid != cam_pid

        # use_sim_time, as the nodes themselves report it through their parameter services.
        assert tools.param(["camera_node", "use_sim_time", "--timeout", "60"]) == 0
        assert tools.param(["sim_node", "use_sim_time", "--timeout", "60"]) == 0
        out = capsys.readouterr().out
        assert "/camera_node use_sim_time = True" in out and "/sim_node use_sim_time = False" in out

        os.kill(sim_pid, signal.SIGKILL)
        new_pid = wait_for(lambda: launch.pid("sim_node") not in (None, sim_pid) and launch.pid("sim_node"), 30, what="respawn")
        assert launch.restarts("sim_node") == 1 and launch.exit_codes("sim_node") == [-signal.SIGKILL]
        assert launch.pid("camera_node") == cam_pid  # the other node is untouched
        # The new process is a working sim_node on the same graph.
        assert tools.param(["sim_node", "task", "--timeout", "60"]) == 0
        assert "/sim_node task = 'stack_blocks'" in capsys.readouterr().out
        assert launch.log("sim_node").count("[launch] ") == 2  # both command lines, in one log

        os.kill(cam_pid, signal.SIGKILL)  # respawn: false -> stays down
        wait_for(lambda: not launch.alive("camera_node"), 20, what="camera_node to be seen dead")
        time.sleep(1.0)
        assert launch.pid("camera_node") is None and launch.restarts("camera_node") == 0
        assert launch.alive("sim_node") and launch.pid("sim_node") == new_pid
    assert group_members({sim_pid, new_pid, cam_pid}) == []


def test_sigterm_leaves_no_process_and_no_shm_file(ros_env, tmp_path):
    launch = LaunchProcess(["sim_cameras", *ONE_CAMERA, "--log-dir", str(tmp_path)], ros_env)
    try:
        sim = wait_for(lambda: launch.pids("started", "sim_node"), 60, what="sim_node start line")[0]
        cam = wait_for(lambda: launch.pids("started", "camera_node"), 60, what="camera_node start line")[0]
        assert f"ROS_DOMAIN_ID={ros_env['ROS_DOMAIN_ID']} (from the environment)" in launch.text()

        def held_by(pid):
            return sorted(b for b, owner in fastdds_shm_owners().items() if owner == pid)

        bases = set(wait_for(lambda: held_by(sim), 60, what="sim_node's Fast DDS shared memory"))
        killed = wait_for(lambda: held_by(cam), 60, what="camera_node's Fast DDS shared memory")
        bases |= set(killed)

        # A SIGKILL leaves Fast DDS files behind; the launcher clears them and respawns the node.
        os.kill(cam, signal.SIGKILL)
        cam2 = wait_for(lambda: launch.pids("respawned", "camera_node"), 30, what="camera_node respawn")[0]
        assert cam2 != cam
        wait_for(lambda: not stale_files(killed), 10, what=f"the killed node's files {stale_files(killed)} to go")
        bases |= set(wait_for(lambda: held_by(cam2), 60, what="the respawned camera_node's shared memory"))

        launch.proc.send_signal(signal.SIGTERM)
        assert launch.proc.wait(timeout=60) == 0
    finally:
        launch.kill()
    assert "[launch] stopping" in launch.text()
    assert group_members({sim, cam, cam2}) == [], launch.text()
    assert stale_files(bases) == [], launch.text()


def test_stale_file_cleanup_spares_live_objects():
    """remove_stale_fastdds_files removes an object nobody holds and keeps one a process holds."""
    import fcntl

    base_dead, base_live = f"fastrtps_rvttest{os.getpid()}a", f"fastrtps_rvttest{os.getpid()}b"
    for base in (base_dead, base_live):
        for f in fastdds_shm_files(base):
            f.write_bytes(b"x")
    holder = open(launcher_mod.SHM_DIR / f"{base_live}_el")
    fcntl.flock(holder, fcntl.LOCK_EX)
    try:
        assert fastdds_shm_owners()[base_live] == os.getpid() and fastdds_shm_owners()[base_dead] == 0
        removed = launcher_mod.remove_stale_fastdds_files([base_dead, base_live])
        assert sorted(removed) == sorted(f.name for f in fastdds_shm_files(base_dead))
        assert all(f.exists() for f in fastdds_shm_files(base_live))
    finally:
        holder.close()
        for f in fastdds_shm_files(base_dead) + fastdds_shm_files(base_live):
            f.unlink(missing_ok=True)


def test_cli_list_and_print(tmp_path):
    env = dict(os.environ, ROS_DOMAIN_ID="0")
    out = subprocess.run([sys.executable, "-m", "rvt_ros.cli", "launch", "--list"], capture_output=True, text=True, env=env)
    assert out.returncode == 0
    assert {"sim_cameras", "sim_demo"} <= {line.split()[0] for line in out.stdout.splitlines() if line.strip()}
    out = subprocess.run(
        [sys.executable, "-m", "rvt_ros.cli", "launch", "sim_cameras", "--print", "--log-dir", str(tmp_path), "sim_node.seed:=7"],
        capture_output=True, text=True, env=env, cwd=REPO,
    )  # fmt: skip
    assert out.returncode == 0, out.stderr
    lines = out.stdout.splitlines()
    assert len(lines) == 2 and "-m rvt_ros.ros.nodes.sim_node" in lines[0] and "__node:=camera_node" in lines[1]
    assert yaml.safe_load((tmp_path / "sim_node.params.yaml").read_text())["/**"]["ros__parameters"]["seed"] == 7


def test_children_die_with_a_killed_launcher(ros_env, tmp_path):
    """Even a SIGKILLed launcher (no chance to clean up) leaves no node behind: the kernel's
    parent-death signal stops them."""
    profile = tmp_path / "one_camera.yaml"
    profile.write_text("nodes:\n  - name: camera_node\n    parameters: {cameras: [front]}\n    respawn: true\n")
    launch = LaunchProcess([str(profile), "--log-dir", str(tmp_path)], ros_env)
    bases = set()
    try:
        cam = wait_for(lambda: launch.pids("started", "camera_node"), 60, what="camera_node start line")[0]
        bases = set(wait_for(lambda: [b for b, p in fastdds_shm_owners().items() if p == cam], 60, what="camera_node up"))
        os.kill(launch.proc.pid, signal.SIGKILL)
        launch.proc.wait(timeout=10)
        wait_for(lambda: not group_members({cam}), 30, what="camera_node to stop after the launcher died")
    finally:
        launch.kill()
        launcher_mod.remove_stale_fastdds_files(bases)  # the launcher could not, this once


def test_a_required_node_that_exits_stops_the_launch(ros_env, tmp_path):
    profile = {
        "nodes": [
            {"name": "sim_node"},
            {"name": "camera_node", "parameters": {"cameras": ["front"]}, "required": True},
        ]
    }
    with Launcher(profile, log_dir=tmp_path, output="log") as launch:
        sim, cam = launch.pid("sim_node"), launch.pid("camera_node")
        wait_for(lambda: "cameras ['front']" in launch.log("camera_node"), 60, what="camera_node up")
        os.kill(cam, signal.SIGTERM)  # a clean exit, but for good: respawn is off
        assert launch.wait(timeout=60), "the launch did not stop after its required node exited"
        assert launch.exit_codes("camera_node") == [0]
        assert not launch.alive("sim_node") and launch.exit_codes("sim_node") == [0]  # SIGINT-ed cleanly
    assert group_members({sim, cam}) == []


def test_claims_a_free_domain_and_gives_children_the_node_env(tmp_path):
    from rvt_ros.ros.env import fastdds_profile

    env = {k: v for k, v in os.environ.items() if k not in ("ROS_DOMAIN_ID", "FASTRTPS_DEFAULT_PROFILES_FILE")}
    profile = {"nodes": [{"name": "cam", "executable": "camera_node", "parameters": {"cameras": ["front"]}}]}
    with Launcher(profile, env=env, log_dir=tmp_path, output="log") as launch:
        assert launch.domain_claimed and 0 <= launch.domain_id <= 232
        lock = Path(f"/tmp/rvt_ros_domains/{launch.domain_id}.lock")
        assert lock.exists()
        environ = Path(f"/proc/{launch.pid('cam')}/environ")

        def exec_env():  # between fork and exec the child still shows our own environment
            items = dict(i.split("=", 1) for i in environ.read_text().split("\0") if "=" in i)
            return items if "ROS_DOMAIN_ID" in items else None

        child_env = wait_for(exec_env, 20, what="the child's exec")
        assert child_env["ROS_DOMAIN_ID"] == str(launch.domain_id)
        assert child_env["FASTRTPS_DEFAULT_PROFILES_FILE"] == fastdds_profile()
        assert sys.prefix in child_env["AMENT_PREFIX_PATH"].split(os.pathsep)
        assert "-r __node:=cam" in launch.log("cam").splitlines()[0]
