"""Process-wide tuning applied by the entry points (CLI, node, benchmarks), never on import.

glibc serves allocations above its mmap threshold (128 KiB, adapted upwards at run time) with
fresh ``mmap`` pages and trims the heap top eagerly, so every DP stage's temporaries (Q arrays,
FFT buffers of a few MB) would be page-faulted in again. Fixing the thresholds keeps them on
the heap: measured 0.55-0.67 s -> 0.40 s for the Grid100, N = 100 reach-avoid DP.
"""

from __future__ import annotations

import ctypes
import ctypes.util

_M_TRIM_THRESHOLD = -1
_M_MMAP_THRESHOLD = -3
_MMAP_THRESHOLD = 32 * 2**20  # glibc's upper limit on 64-bit
_TRIM_THRESHOLD = 256 * 2**20


def tune_allocator() -> bool:
    """Set glibc's mmap and trim thresholds; False where this is not glibc."""
    name = ctypes.util.find_library("c")
    if not name:
        return False
    try:
        libc = ctypes.CDLL(name)
        mallopt = libc.mallopt
    except (OSError, AttributeError):
        return False
    mallopt.argtypes = [ctypes.c_int, ctypes.c_int]
    ok = mallopt(_M_MMAP_THRESHOLD, _MMAP_THRESHOLD) == 1
    return bool(ok and mallopt(_M_TRIM_THRESHOLD, _TRIM_THRESHOLD) == 1)
