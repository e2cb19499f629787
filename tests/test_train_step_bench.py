"""benchmarks/train_step.py reads each step's time from a run's log."""

from __future__ import annotations

import importlib.util
import json
from pathlib import Path

import pytest

from interactron.integrity import seal

SCRIPT = Path(__file__).parents[1] / "benchmarks" / "train_step.py"


def step_seconds(log: Path, warmup: int) -> list[float]:
    """The benchmark's own function, from its script (benchmarks/ is not a package)."""
    spec = importlib.util.spec_from_file_location("train_step", SCRIPT)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module.step_seconds(log, warmup)


def test_step_seconds_skip_warmup_and_rows_that_are_not_steps(tmp_path: Path) -> None:
    rows = [{"step": 1, "minutes": 0.5, "loss": 1.0},  # the warm-up step: graph building
            {"step": 2, "minutes": 0.55, "loss": 0.9},
            {"step": 2, "minutes": 0.9, "test_AP50": 0.7},  # an evaluation row, not a step
            {"step": 3, "minutes": 0.65, "loss": 0.8},
            {"step": 5, "minutes": 0.8, "loss": 0.7}]  # step 4 unlogged: no difference
    log = tmp_path / "log.jsonl"
    log.write_text("\n".join(json.dumps(seal(r)) for r in rows) + "\n")  # as runs write it
    assert step_seconds(log, warmup=1) == pytest.approx([3.0, 6.0])
    assert step_seconds(log, warmup=2) == pytest.approx([6.0])
