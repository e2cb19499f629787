"""Keep freed memory in the process instead of handing it back to the kernel (glibc only).

Second-order meta-steps allocate and free many large tensors (the paper preset's attention
tensors are 135 MB a task and layer). glibc serves each request above 32 MiB with a fresh
``mmap`` and unmaps it on free, so every such tensor is page-faulted and zeroed by the kernel
anew: at the paper size that was a third to half of the step's CPU time (kernel time, millions
of minor faults a step). With mmap off and trimming off, freed blocks go back to malloc's own
heap and the next tensor reuses them already mapped. Numbers are unaffected; the peak resident
set can grow a little (fragmentation), and memory freed is not returned until the process ends.
"""

from __future__ import annotations

import ctypes
import ctypes.util
import sys

M_TRIM_THRESHOLD, M_TOP_PAD, M_MMAP_MAX = -1, -2, -4
_done = False


def keep_freed_memory() -> bool:
    """Turn mmap'ed allocations and heap trimming off for the rest of the process; returns
    whether it could (glibc on Linux). Idempotent."""
    global _done
    if _done:
        return True
    if not sys.platform.startswith("linux"):
        return False
    try:
        libc = ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6")
        mallopt = libc.mallopt
    except (OSError, AttributeError):
        return False
    mallopt.argtypes, mallopt.restype = [ctypes.c_int, ctypes.c_int], ctypes.c_int
    _done = bool(mallopt(M_MMAP_MAX, 0) and mallopt(M_TRIM_THRESHOLD, 2**31 - 1)
                 and mallopt(M_TOP_PAD, 256 << 20))
    return _done
