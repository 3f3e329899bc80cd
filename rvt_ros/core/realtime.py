"""Real-time scheduling for the thread a robot waits on, as ros2_control's controller_manager gives
its update loop: SCHED_FIFO at a priority, where the OS allows it (root, CAP_SYS_NICE, or an
`rtprio` limit in /etc/security/limits.conf), else the normal scheduler and a reason.

On a small machine every other process of the graph (physics, cameras, fusion, /clock in each node)
wakes many times a second; each wakeup can take a core from one of the model's threads, and the
others then wait for it at the next operator (docs/experiments, E047). A thread under SCHED_FIFO is
not preempted by normal threads. Linux applies the policy per thread; a thread inherits it from the
thread that creates it.
"""
from __future__ import annotations

import os
from contextlib import contextmanager


def fifo_allowed(priority: int) -> str | None:
    """None if the calling thread may take SCHED_FIFO at `priority` (1-99), else why not. Tries it
    and leaves the thread as it was."""
    if not 1 <= priority <= 99:
        return f"priority {priority} is not in 1-99"
    if not hasattr(os, "sched_setscheduler"):
        return "this platform has no sched_setscheduler"
    before = os.sched_getscheduler(0), os.sched_getparam(0)
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(priority))
    except PermissionError:
        return ("not permitted (run with CAP_SYS_NICE, or give the user an rtprio limit in "
                "/etc/security/limits.conf, as for ros2_control)")
    os.sched_setscheduler(0, before[0], before[1])
    return None


def set_fifo(priority: int) -> None:
    """The calling thread under SCHED_FIFO at `priority`; raises PermissionError where not allowed."""
    os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(priority))


def set_normal() -> None:
    """The calling thread back under the normal scheduler (SCHED_OTHER)."""
    os.sched_setscheduler(0, os.SCHED_OTHER, os.sched_param(0))


@contextmanager
def fifo(priority: int | None):
    """Run the block under SCHED_FIFO at `priority` (None: unchanged), then the normal scheduler."""
    if priority is None:
        yield
        return
    set_fifo(priority)
    try:
        yield
    finally:
        set_normal()


def fifo_threads() -> int:
    """How many threads of this process run under SCHED_FIFO now."""
    count = 0
    for tid in os.listdir("/proc/self/task"):
        try:
            if os.sched_getscheduler(int(tid)) == os.SCHED_FIFO:
                count += 1
        except (ProcessLookupError, PermissionError):
            continue
    return count
