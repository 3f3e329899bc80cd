"""Child processes that end with their parent (Linux: PR_SET_PDEATHSIG), so a parent killed
without cleaning up (SIGKILL, a closed terminal, a SIGTERM that skips `finally`) leaves none running."""
from __future__ import annotations

import ctypes
import signal
import sys

try:  # resolved at import: a child between fork and exec should do as little as possible
    _prctl = ctypes.CDLL(None, use_errno=True).prctl if sys.platform.startswith("linux") else None
except (OSError, AttributeError):
    _prctl = None
_PR_SET_PDEATHSIG = 1
CAN_DIE_WITH_PARENT = _prctl is not None


def die_with_parent() -> None:
    """The calling process gets SIGTERM when the thread that started it ends (a no-op where the
    platform has no PR_SET_PDEATHSIG). The setting survives exec."""
    if _prctl is not None:
        _prctl(_PR_SET_PDEATHSIG, int(signal.SIGTERM))
