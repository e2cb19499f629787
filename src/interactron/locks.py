"""One writer at a time: an exclusive ``fcntl`` lock per run directory, store and feature cache.

The lock is ``.lock`` in the directory it guards, held for as long as the writer runs and
released by the kernel when it exits (also after ``kill -9``), so a stale file never blocks
anyone; the holder writes its pid and command line into it for the message of the next one.
"""

from __future__ import annotations

import errno
import fcntl
import os
import stat
import sys
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from pathlib import Path

LOCK = ".lock"
_HELD: dict[Path, int] = {}  # directories this process holds -> nesting depth


class LockError(RuntimeError):
    """Another process is writing the directory; the message names it (pid, command)."""


def holder(directory: Path) -> str:
    """Who holds the lock of ``directory``, as written by the holder."""
    try:
        text = (Path(directory) / LOCK).read_text(errors="replace").strip()
    except OSError:
        text = ""
    pid, _, command = text.partition(" ")
    if not pid.isdigit():
        return "another process"
    return f"pid {pid}" + (f" (`{command}`)" if command else "")


@contextmanager
def exclusive(directory: str | Path, what: str, wait: bool = False,
              echo: Callable[[str], None] | None = None) -> Iterator[None]:
    """Hold the lock of ``directory`` (created if missing) while the block runs. Held by
    another process: :class:`LockError` naming it, or with ``wait``, one line to ``echo``
    (default: stderr) and a wait for it."""
    directory = Path(directory)
    directory.mkdir(parents=True, exist_ok=True)
    key = directory.resolve()
    if key in _HELD:  # already ours (a stage run inside another): nothing more to take
        _HELD[key] += 1
        try:
            yield
        finally:
            _HELD[key] -= 1
        return
    fd = _open_lock(directory / LOCK)
    try:
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            who = holder(directory)
            if not wait:
                raise LockError(f"{what} {directory} is being written by {who}; wait for it to "
                                "finish (or stop it), or choose another directory") from None
            (echo or (lambda line: print(line, file=sys.stderr, flush=True)))(
                f"waiting for {who}, which writes {what} {directory}")
            fcntl.flock(fd, fcntl.LOCK_EX)
        os.ftruncate(fd, 0)
        os.write(fd, f"{os.getpid()} {' '.join(_command())}\n".encode())
        _HELD[key] = 1
        yield
    finally:
        _HELD.pop(key, None)
        os.close(fd)  # releases the lock


def _open_lock(path: Path) -> int:
    """The lock file, opened for writing without following a link: a ``.lock`` that is a
    symbolic link, or a hard link to another file, is refused, never truncated."""
    try:
        fd = os.open(path, os.O_RDWR | os.O_CREAT | os.O_NOFOLLOW, 0o644)
    except OSError as exc:
        if exc.errno != errno.ELOOP:
            raise
        fd = None
    if fd is not None:
        info = os.fstat(fd)
        if stat.S_ISREG(info.st_mode) and info.st_nlink == 1:
            return fd
        os.close(fd)
    raise LockError(f"{path} is a link or no plain file; delete {path} (the lock file "
                    "alone) and rerun the same command")


def _command() -> list[str]:
    """This process's command line, shortened for a message."""
    args = list(sys.argv)
    if args and args[0].endswith(("__main__.py", "interactron")):
        args[0] = "interactron"
    line = [a if len(a) < 80 else a[:77] + "..." for a in args]
    return line[:12] + (["..."] if len(line) > 12 else [])
