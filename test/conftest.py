"""Shared fixtures: each test graph gets its own ROS_DOMAIN_ID, and nodes run as real processes."""
from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from rvt_ros.ros.env import claim_domain_id, node_env

os.environ.setdefault("HF_HUB_OFFLINE", "1")
REPO = Path(__file__).resolve().parents[1]


class NodeProcess:
    """An rvt_ros node started as `python -m rvt_ros.ros.nodes.<name> --ros-args -p k:=v ...`."""

    def __init__(self, name: str, env: dict, params: dict | None = None, log_dir: Path | None = None):
        args = [sys.executable, "-m", f"rvt_ros.ros.nodes.{name}", "--ros-args"]
        for k, v in (params or {}).items():
            value = str(v).lower() if isinstance(v, bool) else str(v)
            args += ["-p", f"{k}:={value}"]
        self.name = name
        self.log_path = (log_dir or Path("/tmp")) / f"{name}.log"
        self._log = open(self.log_path, "w")
        self.proc = subprocess.Popen(args, env=env, stdout=self._log, stderr=subprocess.STDOUT, start_new_session=True)

    def log(self) -> str:
        return self.log_path.read_text()

    def alive(self) -> bool:
        return self.proc.poll() is None

    def stop(self, timeout: float = 10.0) -> int:
        """SIGINT (then SIGKILL), then remove the Fast DDS /dev/shm files the node held, which
        Fast DDS 2.14 can leave behind even after a clean exit. Returns the exit code."""
        from rvt_ros.ros.launcher import fastdds_shm_owners, remove_stale_fastdds_files

        held = [base for base, pid in fastdds_shm_owners().items() if pid == self.proc.pid]
        if self.alive():
            os.killpg(self.proc.pid, signal.SIGINT)
            try:
                self.proc.wait(timeout)
            except subprocess.TimeoutExpired:
                os.killpg(self.proc.pid, signal.SIGKILL)
                self.proc.wait()
        remove_stale_fastdds_files(held)
        self._log.close()
        return self.proc.returncode


@pytest.fixture
def one_torch_thread():
    """One torch thread: on the shared, oversubscribed machine two threads run several times slower."""
    import torch

    before = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(before)


@pytest.fixture
def ros_domain():
    """A ROS domain id that no other test graph on this machine uses, held for the test."""
    domain, lock = claim_domain_id()
    yield domain
    lock.close()


@pytest.fixture
def ros_env(ros_domain):
    """The environment for this test's node processes; also applied to the test process itself."""
    env = node_env(ros_domain)
    saved = dict(os.environ)
    os.environ.update(env)
    yield env
    os.environ.clear()
    os.environ.update(saved)


@pytest.fixture
def launch_node(ros_env, tmp_path):
    """launch_node(name, **params) -> NodeProcess; every node is stopped (SIGINT) after the test."""
    started: list[NodeProcess] = []

    def start(name: str, **params) -> NodeProcess:
        node = NodeProcess(name, ros_env, params, tmp_path)
        started.append(node)
        return node

    yield start
    for node in reversed(started):
        node.stop()


@pytest.fixture
def ros_client(ros_env):
    """An rclpy node in the test process, spun in a background thread, on the test's domain."""
    import threading

    import rclpy
    from rclpy.executors import MultiThreadedExecutor

    context = rclpy.Context()
    rclpy.init(context=context)
    node = rclpy.create_node(f"test_client_{os.getpid()}", context=context)
    executor = MultiThreadedExecutor(num_threads=2, context=context)
    executor.add_node(node)
    stop = threading.Event()

    def spin():  # short waits, so teardown can stop it before shutdown destroys what the wait holds
        while not stop.is_set():
            executor.spin_once(timeout_sec=0.05)

    thread = threading.Thread(target=spin, daemon=True)
    thread.start()
    yield node
    stop.set()
    thread.join(timeout=5.0)
    executor.shutdown()
    node.destroy_node()
    rclpy.shutdown(context=context)


class Rec:
    """Keeps every message of a topic (optionally parsed) with its arrival time (time.monotonic()),
    thread-safe, on an rclpy node."""

    def __init__(self, node, msg_type, topic, qos=None, parse=None):
        import threading

        from rvt_ros.ros.qos import reliable

        self._stamped, self.lock, self.parse = [], threading.Lock(), parse
        # default: a deep reader queue, so a busy test process still gets every message
        self.sub = node.create_subscription(msg_type, topic, self._cb, reliable(1000) if qos is None else qos)

    def _cb(self, m):
        with self.lock:
            self._stamped.append((time.monotonic(), self.parse(m) if self.parse else m))

    @property
    def msgs(self) -> list:
        return self.all()

    def all(self) -> list:
        with self.lock:
            return [m for _, m in self._stamped]

    def last(self):
        with self.lock:
            return self._stamped[-1][1] if self._stamped else None

    def stamped(self) -> list:
        """[(arrival time.monotonic() s, message)]"""
        with self.lock:
            return list(self._stamped)


def wait_for(predicate, timeout: float = 20.0, period: float = 0.05, what: str = "condition"):
    """Poll `predicate` until it returns a truthy value; fail the test with `what` on timeout."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        value = predicate()
        if value:
            return value
        time.sleep(period)
    pytest.fail(f"timed out after {timeout:.0f} s waiting for {what}")
