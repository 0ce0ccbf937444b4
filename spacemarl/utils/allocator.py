"""Process-level memory-allocator tuning for fast batched stepping on CPU.

Every env step hands out fresh multi-MB observation tensors. With glibc's default settings such
blocks are mmap-ed and returned to the OS when freed, so each step pays ~1 page fault per 4 KiB
(measured: a 2.6 MB transpose takes 1.6 ms instead of 0.5 ms). Raising the mmap and trim
thresholds keeps freed blocks in the heap for reuse. CPU environments apply it when built;
opt out with SPACEMARL_TUNE_MALLOC=0.
"""
from __future__ import annotations

import ctypes
import ctypes.util
import os
import sys

_M_TRIM_THRESHOLD = -1
_M_MMAP_THRESHOLD = -3
_done = False


def tune_allocator(threshold_bytes: int = 1 << 30) -> bool:
    """Keep freed large blocks for reuse (glibc only). Returns True when applied."""
    global _done
    if _done or os.environ.get("SPACEMARL_TUNE_MALLOC", "1") == "0" or not sys.platform.startswith("linux"):
        return _done
    try:
        libc = ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6")
        ok = libc.mallopt(_M_MMAP_THRESHOLD, threshold_bytes) == 1
        ok &= libc.mallopt(_M_TRIM_THRESHOLD, threshold_bytes) == 1
    except (OSError, AttributeError):
        return False
    _done = bool(ok)
    return _done
