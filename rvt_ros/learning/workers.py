"""Worker processes for in-process episodes (`generate --workers`, `eval --workers`): spawned, not
forked (each builds its own pybullet world and torch state), one torch thread each (more threads
per process only oversubscribe the cores), each with the state its initializer builds. A worker
ends with the process that started it, also when that one is killed mid-run."""
from __future__ import annotations

import multiprocessing as mp
import os
from concurrent.futures import ProcessPoolExecutor

import torch

from rvt_ros.core.memory import keep_freed_memory
from rvt_ros.core.processes import die_with_parent


def _start(parent: int, initializer, initargs: tuple) -> None:
    die_with_parent()
    if os.getppid() != parent:  # it died before we asked
        os._exit(1)
    torch.set_num_threads(1)
    keep_freed_memory()
    if initializer is not None:
        initializer(*initargs)


def spawn_pool(workers: int, initializer=None, initargs: tuple = ()) -> ProcessPoolExecutor:
    """`workers` spawned processes that each run initializer(*initargs) once if given (a module-level
    function: it is pickled by name)."""
    return ProcessPoolExecutor(max_workers=workers, mp_context=mp.get_context("spawn"), initializer=_start,
                               initargs=(os.getpid(), initializer, tuple(initargs)))
