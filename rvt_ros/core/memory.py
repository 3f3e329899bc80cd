"""How this process's C library hands out memory for tensor work on the CPU.

A decision allocates and frees tensors of 2-30 MB at every layer. glibc's malloc serves large
blocks with fresh mmap pages (above its dynamic threshold) and trims the freed heap, so each pass
page-faults its buffers in again; keeping freed blocks for reuse made the shipped model's forward
pass about 15 % faster with the same numbers (docs/experiments/E029).
"""
from __future__ import annotations

import ctypes
import platform

M_TRIM_THRESHOLD, M_MMAP_THRESHOLD = -1, -3  # glibc's mallopt parameters (malloc.h)
MMAP_THRESHOLD_BYTES = 32 << 20  # glibc's largest: blocks below it come from the heap
TRIM_THRESHOLD_BYTES = 1 << 30  # freed heap kept for reuse before any is returned


def keep_freed_memory() -> bool:
    """Have glibc's malloc keep large freed blocks for reuse (mallopt; fixed thresholds also end its
    dynamic adjustment). The process keeps up to TRIM_THRESHOLD_BYTES of freed heap. Returns
    whether it was set: False where the C library is not glibc."""
    if platform.system() != "Linux" or platform.libc_ver()[0] != "glibc":
        return False
    libc = ctypes.CDLL(None)
    return bool(libc.mallopt(M_MMAP_THRESHOLD, MMAP_THRESHOLD_BYTES)) and bool(libc.mallopt(M_TRIM_THRESHOLD, TRIM_THRESHOLD_BYTES))
