"""The gate experiment: its targets judge a row as issue 40 states them, it reads the view rows
from a view_ceiling result by name, and on the smoke store it scores every method-free row."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

from interactron.experiments.gate import TARGETS, VIEWS, Target, view_rows
from interactron.experiments.results import new_result, row


def test_targets_judge_a_row_as_the_gate_states_it() -> None:
    band = TARGETS["single-frame AP50"]
    assert band.passes(0.448, None) and not band.passes(0.693, None)
    premise = TARGETS["premise (P)"]
    assert premise.passes(10.5, 2.0)
    assert not premise.passes(10.5, -0.1), "the interval must be clear of 0"
    assert not premise.passes(2.5, 1.3)
    assert Target(6.0).passes(6.0, None) and not Target(6.0).passes(5.9, 3.0)
    assert premise.text() == ">= +10, interval > 0" and band.text() == "0.4–0.55"


def test_view_rows_are_read_from_a_view_ceiling_result_by_name() -> None:
    views = new_result("view_ceiling", [])
    for i, name in enumerate(VIEWS.values()):
        views.rows.append(row(name.format(t=0.5), "val", "AP50 gain", 2.0 + i, (1.0, 3.0 + i)))
        views.rows.append(row(name.format(t=0.3), "val", "AP50 gain", -9.0, (-10.0, -8.0)))
    got = view_rows(views, 0.5)
    assert [v["gain"] for v in got.values()] == [2.0, 3.0]
    assert got["views, own classes, whole tree"]["hi"] == 4.0
    with pytest.raises(ValueError, match="without --geometric-only"):
        view_rows(new_result("view_ceiling", []), 0.5)


def test_the_gate_scores_its_method_free_rows_on_the_smoke_store(
        smoke_store: Path, smoke_detector: Path, tmp_path: Path) -> None:
    out = tmp_path / "gate.json"
    res = subprocess.run([sys.executable, "-m", "interactron.experiments", "gate", "--store",
                          str(smoke_store), "--detector", str(smoke_detector), "--resamples",
                          "20", "--skip-views", "--out", str(out)],
                         capture_output=True, text=True, timeout=600)
    assert res.returncode == 0, res.stderr[-2000:]
    rows = {r["name"]: r for r in json.loads(out.read_text())["rows"]}
    assert set(rows) == {"single-frame AP50", "premise (P)", "one true frame-0 step"}
    assert all(r["passes"] in (True, False) and r["target"] for r in rows.values())
    step = rows["one true frame-0 step"]
    assert step["ci_low"] <= step["value"] <= step["ci_high"]
    assert "the gate" in res.stdout and ("passes the gate" in res.stdout
                                         or "fails the gate" in res.stdout)
