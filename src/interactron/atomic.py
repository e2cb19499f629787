"""Atomic file writes: write a hidden sibling, flush it to disk, rename it into place.

Readers (and a rerun after ``kill -9``) never see a half-written file under the final name.
"""

from __future__ import annotations

import os
from pathlib import Path


def temp_path(path: Path) -> Path:
    """A hidden sibling of ``path`` unique to this process (its parent is created)."""
    path.parent.mkdir(parents=True, exist_ok=True)
    return path.with_name(f".{path.name}.{os.getpid()}.tmp")


def commit(tmp: Path, path: Path) -> None:
    """Flush ``tmp`` to disk and rename it to ``path`` (atomic on POSIX)."""
    with open(tmp, "rb+") as fh:
        os.fsync(fh.fileno())
    os.replace(tmp, path)


def write_bytes(path: Path, data: bytes) -> None:
    """Write ``data`` to ``path`` atomically."""
    tmp = temp_path(path)
    tmp.write_bytes(data)
    commit(tmp, path)
