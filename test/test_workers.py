"""Spawned worker processes (rvt_ros.learning.workers) end with the process that started them,
even when it is SIGKILLed in the middle of a task."""
from __future__ import annotations

import contextlib
import os
import signal
import subprocess
import sys
import time

SCRIPT = """
import time
from rvt_ros.learning.workers import spawn_pool

def busy(seconds):
    import os, time
    print(os.getpid(), flush=True)
    time.sleep(seconds)

if __name__ == "__main__":
    pool = spawn_pool(2)
    for _ in range(2):
        pool.submit(busy, 600)
    time.sleep(600)
"""


def alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    with open(f"/proc/{pid}/stat") as f:  # a zombie is dead
        return f.read().split(") ")[-1][0] != "Z"


def test_workers_end_with_a_killed_parent(tmp_path):
    script = tmp_path / "parent.py"
    script.write_text(SCRIPT)
    parent = subprocess.Popen([sys.executable, str(script)], stdout=subprocess.PIPE, text=True)
    workers = []
    try:
        workers += [int(parent.stdout.readline()) for _ in range(2)]  # both busy in a task
        assert all(alive(pid) for pid in workers)
        os.kill(parent.pid, signal.SIGKILL)
        parent.wait(timeout=10)
        deadline = time.monotonic() + 10
        while any(alive(pid) for pid in workers) and time.monotonic() < deadline:
            time.sleep(0.1)
        assert not any(alive(pid) for pid in workers), workers
    finally:
        for pid in [parent.pid, *workers]:  # none left behind when it fails
            with contextlib.suppress(ProcessLookupError):
                os.kill(pid, signal.SIGKILL)
