"""Fast DDS shared-memory files in /dev/shm: which process holds each, and removing the ones
nobody holds any more (Fast DDS leaves them behind after a SIGKILL)."""
from __future__ import annotations

import fcntl
import os
import sys
from pathlib import Path

SHM_DIR = Path("/dev/shm")


def _flock_owners() -> dict[tuple[int, int], int]:
    """(device, inode) -> pid for every flock on the machine, from /proc/locks."""
    owners = {}
    try:
        lines = Path("/proc/locks").read_text().splitlines()
    except OSError:
        return owners
    for line in lines:
        fields = line.split()
        if "->" in fields:  # a blocked waiter, not a holder
            continue
        try:
            pid = int(fields[4])
            major, minor, inode = fields[5].split(":")
            owners[(os.makedev(int(major, 16), int(minor, 16)), int(inode))] = pid
        except (IndexError, ValueError):
            continue
    return owners


def fastdds_shm_files(base: str) -> list[Path]:
    """All /dev/shm files of one Fast DDS shared-memory object: the object, its `_el` lock file and,
    for a port, its `sem.<base>_mutex` semaphore."""
    return [SHM_DIR / base, SHM_DIR / f"{base}_el", SHM_DIR / f"sem.{base}_mutex"]


def fastdds_shm_owners() -> dict[str, int]:
    """Fast DDS shared-memory objects in /dev/shm -> pid of the process that holds them.

    Fast DDS names a segment `fastrtps_<16 hex>` and a port `fastrtps_port<N>` (`fast_datasharing_*`
    for data sharing). Each has a `<base>_el` file that its owner keeps flock-ed while alive; that is how
    Fast DDS itself tells a zombie from a live one. Objects nobody holds map to pid 0.
    """
    owners = _flock_owners()
    result = {}
    for el in list(SHM_DIR.glob("fastrtps_*_el")) + list(SHM_DIR.glob("fast_datasharing_*_el")):
        try:
            st = el.stat()
        except OSError:
            continue
        result[el.name[: -len("_el")]] = owners.get((st.st_dev, st.st_ino), 0)
    return result


def _is_unlocked(path: Path) -> bool:
    """True when nobody holds a flock on `path` (we take and release it at once)."""
    try:
        fd = os.open(path, os.O_RDONLY)
    except OSError:
        return False
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        return True
    except OSError:
        return False
    finally:
        os.close(fd)  # closing drops our lock


def remove_stale_fastdds_files(bases, require_lock_file: bool = False) -> list[str]:
    """Remove the files of those Fast DDS objects (names as from fastdds_shm_owners) that no live
    process holds any more. An object another process has taken over since is kept. Returns the
    removed file names.

    Even a clean shutdown can leave a port without its `_el` (seen with Fast DDS 2.14 when two
    participants close together); with no lock file nobody listens there, so such an object counts as
    stale, unless `require_lock_file` (for objects we cannot attribute to our own children)."""
    removed = []
    for base in bases:
        el = SHM_DIR / f"{base}_el"
        if (el.exists() and not _is_unlocked(el)) or (require_lock_file and not el.exists()):
            continue
        for f in fastdds_shm_files(base):
            try:
                f.unlink()
                removed.append(f.name)
            except FileNotFoundError:
                pass
            except OSError as e:  # another user's file: report, do not fail the stop
                print(f"[launch] cannot remove {f}: {e}", file=sys.stderr)
    return removed
