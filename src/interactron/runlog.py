"""A training run's log: one JSON line per entry (log.jsonl) and the same scalars in
TensorBoard (tb/), both under the run directory; appended to when a run resumes."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any


class RunLog:
    def __init__(self, out: Path) -> None:
        from torch.utils.tensorboard import SummaryWriter  # slow import: only when training

        self.file = open(out / "log.jsonl", "a")  # noqa: SIM115 - closed by close()
        self.tb = SummaryWriter(str(out / "tb"))

    def record(self, entry: dict[str, Any]) -> None:
        """Write ``entry`` (which holds ``step``); its numbers also go to TensorBoard."""
        self.file.write(json.dumps(entry) + "\n")
        self.file.flush()
        for k, v in entry.items():
            if isinstance(v, int | float) and k != "step":
                self.tb.add_scalar(k, v, entry["step"])

    def close(self) -> None:
        self.file.close()
        self.tb.close()
