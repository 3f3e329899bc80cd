"""The process environment every rvt_ros node runs in (no rclpy here).

`node_env()` is what the launcher and the tests give child processes: a ROS domain, the shipped
Fast DDS profile and the ament prefix. Children inherit the full parent environment, because the
ROS wheels' start-up hook re-executes Python to set LD_LIBRARY_PATH.
"""
from __future__ import annotations

import fcntl
import os
import sys
from importlib import resources
from pathlib import Path

#: Fast DDS uses UDP ports 7400 + 250 * domain, so valid ids on Linux are 0..232.
MAX_DOMAIN_ID = 232
_LOCK_DIR = Path("/tmp/rvt_ros_domains")


def fastdds_profile() -> str:
    """Path of the shipped Fast DDS profile (large SHM segment + UDPv4)."""
    return str(resources.files("rvt_ros") / "config" / "fastdds.xml")


def claim_domain_id(first: int = 100, last: int = MAX_DOMAIN_ID) -> tuple[int, object]:
    """Claim a ROS domain id no other rvt_ros process on this machine holds.

    Returns (domain_id, lock). The claim lasts while `lock` (an open file with an flock) is alive,
    so concurrent test runs and launchers never share a graph.
    """
    _LOCK_DIR.mkdir(exist_ok=True)
    start = first + os.getpid() % (last - first + 1)
    for k in range(last - first + 1):
        domain = first + (start - first + k) % (last - first + 1)
        f = open(_LOCK_DIR / f"{domain}.lock", "w")
        try:
            fcntl.flock(f, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError:
            f.close()
            continue
        return domain, f
    raise RuntimeError(f"no free ROS domain id in {first}..{last}")


def node_env(domain_id: int | None = None, base: dict | None = None) -> dict:
    """Environment for an rvt_ros child process: `base` (default os.environ) plus the domain,
    the Fast DDS profile (unless one is already set) and AMENT_PREFIX_PATH (the venv prefix)."""
    env = dict(os.environ if base is None else base)
    if domain_id is not None:
        env["ROS_DOMAIN_ID"] = str(domain_id)
    env.setdefault("FASTRTPS_DEFAULT_PROFILES_FILE", fastdds_profile())
    env.setdefault("RMW_IMPLEMENTATION", "rmw_fastrtps_cpp")
    prefixes = [p for p in env.get("AMENT_PREFIX_PATH", "").split(os.pathsep) if p]
    if sys.prefix not in prefixes:
        env["AMENT_PREFIX_PATH"] = os.pathsep.join(prefixes + [sys.prefix])
    env.setdefault("HF_HUB_OFFLINE", "1")
    env.setdefault("PYTHONUNBUFFERED", "1")
    return env
