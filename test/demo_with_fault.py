"""`rvt-ros demo` with a fault injected: SIGKILL one node of its graph as soon as the episode runs
(test_demo runs this as a process, as it runs the demo).

    python test/demo_with_fault.py NODE [demo arguments...]
"""
import os
import signal
import sys

from rvt_ros.ros.demo import main


def kill_once_running(node: str):
    """A during_episode hook: SIGKILL `node` once the policy has taken the command."""
    killed: list[int] = []

    def hook(launch, started: bool, actions: int) -> None:
        pid = launch.pid(node)
        if started and not killed and pid is not None:
            print(f"demo_with_fault: SIGKILL {node} (pid {pid}) while the episode runs", flush=True)
            os.kill(pid, signal.SIGKILL)
            killed.append(pid)

    return hook


if __name__ == "__main__":
    sys.exit(main(sys.argv[2:], during_episode=kill_once_running(sys.argv[1])))
