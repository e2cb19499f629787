"""Keep freed memory in the process instead of handing it back to the kernel (glibc only),
or hand it back at once where a loop would otherwise hoard it (:func:`release_freed_memory`).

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
import functools
import sys

M_TRIM_THRESHOLD, M_TOP_PAD, M_MMAP_MAX = -1, -2, -4
_done = False


@functools.cache
def _libc() -> ctypes.CDLL | None:
    """glibc, on Linux; None elsewhere."""
    if not sys.platform.startswith("linux"):
        return None
    try:
        return ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6")
    except OSError:
        return None


def keep_freed_memory() -> bool:
    """Turn mmap'ed allocations and heap trimming off for the rest of the process; returns
    whether it could (glibc on Linux). Idempotent."""
    global _done
    if _done:
        return True
    mallopt = getattr(_libc(), "mallopt", None)
    if mallopt is None:
        return False
    mallopt.argtypes, mallopt.restype = [ctypes.c_int, ctypes.c_int], ctypes.c_int
    _done = bool(mallopt(M_MMAP_MAX, 0) and mallopt(M_TRIM_THRESHOLD, 2**31 - 1)
                 and mallopt(M_TOP_PAD, 256 << 20))
    return _done


def release_freed_memory() -> bool:
    """Hand the heap's free pages back to the kernel now (glibc's ``malloc_trim``); returns
    whether it could. A loop that frees big buffers between small objects it keeps (the
    feature-cache build: ~0.17 MB a frame, 16 GB for a 7-frame store's training split) leaves
    them free inside malloc, counted in the resident set, unless they are released."""
    trim = getattr(_libc(), "malloc_trim", None)
    if trim is None:
        return False
    trim.argtypes, trim.restype = [ctypes.c_size_t], ctypes.c_int
    trim(0)
    return True
