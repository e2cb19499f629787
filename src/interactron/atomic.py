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


def check_writable(path: Path) -> None:
    """Raise the OSError a write of ``path`` would meet (a name too long, a folder that cannot
    be made or written), before any work: its temporary is created and removed again."""
    tmp = temp_path(path)
    os.close(os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o644))
    tmp.unlink()


def write_bytes(path: Path, data: bytes) -> None:
    """Write ``data`` to ``path`` atomically. A failed write (disk full, file-size limit)
    raises its OSError, leaves the previous ``path`` as it was and no temporary behind."""
    tmp = temp_path(path)
    try:
        tmp.write_bytes(data)
        commit(tmp, path)
    except OSError as exc:
        tmp.unlink(missing_ok=True)
        if exc.filename is None:  # a failed write names no file: name the one meant
            raise OSError(exc.errno, exc.strerror, str(path)) from exc
        raise
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
