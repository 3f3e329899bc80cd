"""rvt_ros.core.realtime: SCHED_FIFO for the deciding thread where the OS allows it, and threads
made under it inherit it (how torch's worker threads get it)."""
import os
import threading

import pytest

from rvt_ros.core import realtime


def test_out_of_range_priorities_are_refused_with_a_reason():
    assert "not in 1-99" in realtime.fifo_allowed(0)
    assert "not in 1-99" in realtime.fifo_allowed(100)


def test_fifo_runs_the_block_real_time_and_threads_made_in_it_inherit_it():
    refused = realtime.fifo_allowed(10)
    if refused is not None:  # an unprivileged user without an rtprio limit: the reason says what to do
        assert "not permitted" in refused and "rtprio" in refused
        with pytest.raises(PermissionError):
            realtime.set_fifo(10)
        return
    assert os.sched_getscheduler(0) == os.SCHED_OTHER
    seen = {}
    with realtime.fifo(10):
        assert os.sched_getscheduler(0) == os.SCHED_FIFO and os.sched_getparam(0).sched_priority == 10
        assert realtime.fifo_threads() >= 1
        t = threading.Thread(target=lambda: seen.update(policy=os.sched_getscheduler(0)))
        t.start()
        t.join()
    assert seen["policy"] == os.SCHED_FIFO  # made under it: inherited
    assert os.sched_getscheduler(0) == os.SCHED_OTHER  # and the block's thread is back
    with realtime.fifo(None):
        assert os.sched_getscheduler(0) == os.SCHED_OTHER
