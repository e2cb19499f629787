"""A training run's log: one sealed JSON line per entry (log.jsonl) and the same scalars in
TensorBoard (tb/), both under the run directory; appended to when a run resumes. A line that a
kill cut short is dropped when the run resumes, and so are the entries of steps past the
checkpoint it resumes from (the run logs them again); a damaged line is named when the log is
read."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

from interactron import atomic
from interactron.integrity import parse_json, seal

LOG_FIX = "delete that line (or the whole log: only the curves are lost)"


def _step(line: bytes) -> int | None:
    """The ``step`` of a log line; None for a line that is no entry (named when read)."""
    try:
        entry = json.loads(line)
    except ValueError:
        return None
    step = entry.get("step") if isinstance(entry, dict) else None
    return step if isinstance(step, int) else None


def kept_lines(data: bytes, step: int) -> bytes:
    """The lines of a log that a run resuming at ``step`` keeps: none that a kill cut short
    (a line without its end), none of a later step (a kill between checkpoints left them;
    the resumed run logs them again)."""
    lines = data.splitlines(keepends=True)
    if lines and not lines[-1].endswith(b"\n"):
        lines.pop()
    return b"".join(ln for ln in lines if (_step(ln) or 0) <= step)


class RunLog:
    """The log of a run that resumes at ``step`` (0: from its start)."""

    def __init__(self, out: Path, step: int = 0) -> None:
        from torch.utils.tensorboard import SummaryWriter  # slow import: only when training

        path = out / "log.jsonl"
        if path.is_file():
            data = path.read_bytes()
            kept = kept_lines(data, step)
            if kept != data:
                atomic.write_bytes(path, kept)
        self.file = open(path, "a")  # noqa: SIM115 - closed by close()
        self.tb = SummaryWriter(str(out / "tb"), purge_step=step + 1)  # hides its later steps

    def record(self, entry: dict[str, Any]) -> None:
        """Write ``entry`` (which holds ``step``); its numbers also go to TensorBoard."""
        self.file.write(json.dumps(seal(entry)) + "\n")
        self.file.flush()
        for k, v in entry.items():
            if isinstance(v, int | float) and k != "step":
                self.tb.add_scalar(k, v, entry["step"])

    def close(self) -> None:
        self.file.close()
        self.tb.close()


def read_log(path: Path) -> list[dict[str, Any]]:
    """The entries of a run's log, each line's seal checked; a damaged line raises
    :class:`~interactron.integrity.DamagedFile` naming it, an unsealed one (an older layout)
    names ``interactron migrate``."""
    entries = []
    for k, line in enumerate(path.read_bytes().splitlines(), 1):
        if line.strip():
            entries.append(parse_json(line, f"{path} line {k}", LOG_FIX))
    return entries
