"""A training run's log: one sealed JSON line per entry (log.jsonl) and the same scalars in
TensorBoard (tb/), both under the run directory; appended to when a run resumes. A line that a
kill cut short is dropped when the run resumes; a damaged line is named when the log is read."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

from interactron.integrity import parse_json, seal

LOG_FIX = "delete that line (or the whole log: only the curves are lost)"


class RunLog:
    def __init__(self, out: Path) -> None:
        from torch.utils.tensorboard import SummaryWriter  # slow import: only when training

        path = out / "log.jsonl"
        if path.is_file():  # a kill mid-line leaves a line without its end: never complete
            data = path.read_bytes()
            if data and not data.endswith(b"\n"):
                with open(path, "r+b") as fh:
                    fh.truncate(data.rfind(b"\n") + 1)
        self.file = open(path, "a")  # noqa: SIM115 - closed by close()
        self.tb = SummaryWriter(str(out / "tb"))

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
    """The entries of a run's log, each line checked (lines written before seals as they
    are); a damaged line raises :class:`~interactron.integrity.DamagedFile` naming it."""
    entries = []
    for k, line in enumerate(path.read_bytes().splitlines(), 1):
        if line.strip():
            entries.append(parse_json(line, f"{path} line {k}", LOG_FIX))
    return entries
