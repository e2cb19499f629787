"""Silencing pybullet, whose C code prints to the raw stdout/stderr file descriptors."""

from __future__ import annotations

import contextlib
import os
import sys
from collections.abc import Iterator


@contextlib.contextmanager
def quiet_fds() -> Iterator[None]:
    """Redirect fds 1 and 2 to /dev/null for the duration (``sys.stdout`` cannot catch C)."""
    sys.stdout.flush()
    sys.stderr.flush()
    saved = [os.dup(1), os.dup(2)]
    devnull = os.open(os.devnull, os.O_WRONLY)
    try:
        os.dup2(devnull, 1)
        os.dup2(devnull, 2)
        yield
    finally:
        os.dup2(saved[0], 1)
        os.dup2(saved[1], 2)
        for fd in (*saved, devnull):
            os.close(fd)


with quiet_fds():  # its import prints the build date
    import pybullet

__all__ = ["pybullet", "quiet_fds"]
