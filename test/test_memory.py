"""rvt_ros.core.memory: a forward pass reuses freed memory instead of page-faulting it in afresh."""
import subprocess
import sys

import pytest

from rvt_ros.core.memory import keep_freed_memory

# minor page faults of each of 8 forward passes of the cpu preset (the shipped model's size), one copy
PROGRAM = """
import ctypes, resource, sys, torch
from rvt_ros.core.memory import M_MMAP_THRESHOLD, keep_freed_memory
if sys.argv[1] == "keep":
    assert keep_freed_memory()
else:  # glibc's starting threshold, pinned: its dynamic rise after large frees comes at no fixed pass
    assert ctypes.CDLL(None).mallopt(M_MMAP_THRESHOLD, 128 << 10)
from rvt_ros.policy.mvt import MVT, MVTConfig
torch.set_num_threads(2)
c = MVTConfig.preset("cpu")
model = MVT(c).eval()
views = torch.rand(1, c.num_views, c.in_channels, c.image_size, c.image_size)
proprio, lang = torch.rand(1, c.proprio_dim), torch.randn(1, c.lang_len, c.lang_dim)
mask = torch.arange(c.lang_len)[None] < 12
faults = []
with torch.no_grad():
    for _ in range(8):
        before = resource.getrusage(resource.RUSAGE_SELF).ru_minflt
        model(views, proprio, lang, mask)
        faults.append(resource.getrusage(resource.RUSAGE_SELF).ru_minflt - before)
print(" ".join(map(str, faults)))
"""


def page_faults(mode: str) -> list[int]:
    out = subprocess.run([sys.executable, "-c", PROGRAM, mode], capture_output=True, text=True, check=True).stdout
    return [int(x) for x in out.split()]


@pytest.mark.skipif(not keep_freed_memory(), reason="the C library is not glibc")
def test_forward_passes_reuse_freed_memory_without_page_faults():
    default, kept = page_faults("default"), page_faults("keep")
    # warm passes (3-7): with glibc's default thresholds the buffers are unmapped or trimmed and
    # faulted in again (~4000 pages a pass here); kept, nearly all come from the heap (a pass may
    # fault a few hundred)
    assert sum(default[3:]) > 5000, default
    assert 5 * sum(kept[3:]) < sum(default[3:]), (default, kept)
