"""`interactron reproduce --preset smoke`: every stage runs, the report is well-formed, a rerun
(also after kill -9) redoes nothing, and a changed config never overwrites a finished run."""

from __future__ import annotations

import importlib
import json
import os
import re
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import matplotlib.image as mpimg
import pytest
from typer.testing import CliRunner

from interactron import reproduce
from interactron.ablations import REGISTRY, in_domain
from interactron.cli import app
from interactron.data.store import Store
from interactron.integrity import read_json
from interactron.methods import TRAINABLE
from interactron.report import LADDER
from interactron.reproduce import ABLATIONS

KILL_AFTER = "train multi-frame seed0"  # the stage after which the first run is killed


def stages_line(output: str) -> dict[str, str]:
    """stage -> 'run' | 'cached' from the command's progress lines (progress bars interleave)."""
    found = re.findall(r"\[(run|cached)\] +([^\r\n]+)", output)
    return {name.strip(): status for status, name in found}


def test_reproduce_smoke_runs_every_stage_then_skips_them(tmp_path: Path) -> None:
    args = ["reproduce", "--preset", "smoke", "--out", str(tmp_path / "out")]
    # 1. a run killed with SIGKILL once a training stage has been recorded
    proc = subprocess.Popen([sys.executable, "-m", "interactron", *args],
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
                            env={**os.environ, "OMP_NUM_THREADS": "1"})
    stages = tmp_path / "out" / "stages.json"
    deadline = time.time() + 300
    while time.time() < deadline and proc.poll() is None:
        if stages.is_file() and KILL_AFTER in stages.read_text():
            proc.send_signal(signal.SIGKILL)
            break
        time.sleep(0.05)
    proc.wait()
    assert proc.returncode == -signal.SIGKILL, "the smoke study ended before it could be killed"
    before = read_json(stages, "")  # without its seal
    assert KILL_AFTER in before and "collect" in before

    # 2. the same command finishes the study, redoing nothing that was recorded
    res = CliRunner().invoke(app, args)
    assert res.exit_code == 0, res.output
    seen = stages_line(res.output)
    assert all(seen[name] == "cached" for name in before), seen
    assert {n for n, s in seen.items() if s == "run"} - {"report"}, "nothing was left to run?"

    report = tmp_path / "out" / "report"
    text = (report / "report.md").read_text()
    assert "This is the smoke preset" in text and "An AP of -1 means" in text
    for store in ("smoke", "smoke-alt", "smoke-frames4"):  # everything under --out
        assert (tmp_path / "out" / "data" / store / "manifest.json").is_file(), store
    for title in ("Main table", "No train at test", "Repeated first frame",
                  "Hand-designed test-time", "Number of frames", "Transfer", "In-domain controls",
                  "Budget"):
        assert title in text, title
    results = json.loads((report / "results.json").read_text())
    assert set(results["summary"]) == {"main", "no-train", "repeated", "peers", "levers",
                                       "frames", "transfer", "in-domain"}
    assert set(results["summary"]) == {"main", *(a.table for a in REGISTRY.values() if a.table)}
    assert len(results["summary"]["in-domain"]) == len(in_domain.IN_DOMAIN)
    assert "## Headroom: what the ingredients allow" in text
    for split in ("test", "val", "holdout"):  # the ceilings, scored like the rows
        head = results["headroom"][split]
        assert len(head["rows"]) == 8 and any(r.startswith("oracle") for r in head["rows"])
        assert sum(r.startswith("premise (P)") for r in head["rows"]) == 2  # 1 and 3 steps
        for row in head["rows"].values():
            gain = row["gain"]["AP50"]
            assert gain["lo"] <= gain["gain"] <= gain["hi"], (split, row)
        shares = {p["policy"].split(" ")[0]: p["missed_reached"] for p in head["reach"]["rows"]}
        assert 0 <= shares["random"] <= shares["the"] <= 1, shares  # the best one ≥ random
    assert set(results["summary"]["main"]) == {"single-frame", "multi-frame",
                                               "interactron-rand", "interactron"}
    levers = {row.split(", ")[0] for row in results["summary"]["levers"]}
    assert levers == {"interactron-rand", "interactron"}, levers  # each lever on its method
    for table in results["summary"].values():
        for row in table.values():
            assert 0 <= row["AP50"] <= 1 and row["seeds"] >= 1
    assert len(results["budget"]) == len(seen) - 1  # every stage but the report, timed
    for png in ("ap50.png", "curves.png", "frames.png", "headroom.png", "rollout_0.png",
                "rollout_1.png"):
        image = mpimg.imread(report / png)
        assert image.ndim == 3 and min(image.shape[:2]) > 50, png
        assert f"({png})" in text
    assert len(ABLATIONS) == 10
    for store in ("smoke_val", "smoke_holdout"):  # the scenes outside the test split
        assert (tmp_path / "out" / "data" / store / "manifest.json").is_file(), store
    assert "Gains with their uncertainty" in text and "Table 1's ladder" in text
    claims = [line for line in text.splitlines() if line.startswith(("- Table 1: ",
                                                                      "- Table 2: "))]
    assert len(claims) >= 5 and all("over tasks)." in line for line in claims), claims
    frames = results["frames_gains"]["test"]  # Table 4's rows, with their intervals
    for method in ("interactron", "multi-frame"):
        for n in (3, 4):
            gain = frames[f"{method} ({n} frames, 2 tasks)"]["gain"]["AP50"]
            assert gain["lo"] <= gain["gain"] <= gain["hi"], (method, n)
        step = frames[f"{method} (4 frames, 2 tasks) > {method} (3 frames, 2 tasks)"]
        assert step["verdict"] in ("holds", "tie", "does NOT hold")
    assert "## Gains with more frames" in text and "Longer trajectories" in text
    deep = json.loads((tmp_path / "out" / "data" / "smoke-frames4" / "manifest.json")
                      .read_text())["identity"]["collect"]
    assert deep["n_train_tasks"] == 2 and deep["depth"] == 3  # the first 2 of the 3 tasks
    first = [Store(tmp_path / "out" / "data" / name).task("train", 1).attrs
             for name in ("smoke", "smoke-frames4")]
    assert [(a["scene"], a["episode"]) for a in first] == [(first[0]["scene"],
                                                           first[0]["episode"])] * 2
    few = read_json(tmp_path / "out" / "ablations" / "frames3-2tasks" / "interactron" / "seed0"
                    / "meta.json", "")
    assert few["tasks_trained_on"] == 2 and few["train_tasks"] == 3
    assert "## Gains in the alt appearance domain" in text  # Table 2's, with their intervals
    alt = results["transfer_gains"]["alt"]
    assert {"single-frame (alt domain included)", *LADDER} <= set(alt), set(alt)
    assert "results" not in results["rows"]["transfer"]["interactron"][0]
    for split in ("test", "val", "holdout"):
        rows = results["scenes"][split]
        assert set(LADDER) <= set(rows), split
        for row in (*LADDER[1:], "interactron-rand (repeated first frame)"):
            gain = rows[row]["gain"]["AP50"]
            assert gain["lo"] <= gain["gain"] <= gain["hi"], (split, row)

    # 3. a rerun redoes nothing and rewrites no weights
    weights = sorted((tmp_path / "out").rglob("model.safetensors"))
    stamps = [w.stat().st_mtime_ns for w in weights]
    res = CliRunner().invoke(app, args)
    assert res.exit_code == 0, res.output
    seen = stages_line(res.output)
    assert {n for n, s in seen.items() if s == "run"} == {"report"}, seen
    assert [w.stat().st_mtime_ns for w in weights] == stamps

    # 4. another config over the same output refuses in one line and overwrites nothing
    res = CliRunner().invoke(app, [*args, "--set", "train.epochs=2"])
    assert res.exit_code == 2
    assert "another config" in res.output and "--out" in res.output
    assert len(res.output.strip().splitlines()[-1]) < 300
    assert [w.stat().st_mtime_ns for w in weights] == stamps


def test_reproduce_trains_and_scores_every_seed(tmp_path: Path,
                                               monkeypatch: pytest.MonkeyPatch) -> None:
    """--seeds 2: every trained row of the main table holds two seeds, all trained and scored
    on the one store the preset collected."""
    res = CliRunner().invoke(app, ["reproduce", "--preset", "smoke", "--seeds", "2",
                                   "--ablations", "none", "--out", str(tmp_path / "out")])
    assert res.exit_code == 0, res.output
    main = json.loads((tmp_path / "out" / "report" / "results.json").read_text())["summary"][
        "main"]
    assert {row: main[row]["seeds"] for row in main} == {
        "single-frame": 1, "multi-frame": 2, "interactron-rand": 2, "interactron": 2}

    # seed 0's runs as if shipped (their training files left out): a second study copies them,
    # with the test metrics their training wrote, and trains seed 1 again
    shipped = tmp_path / "shipped" / "smoke"
    shutil.copytree(tmp_path / "out" / "detector", shipped / "detector",
                    ignore=shutil.ignore_patterns("features"))
    for method in TRAINABLE:
        (shipped / method).mkdir(parents=True)
        for name in ("config.yaml", "meta.json", "model.safetensors"):  # what checkpoints/ has
            shutil.copy2(tmp_path / "out" / method / "seed0" / name, shipped / method / name)
    monkeypatch.setattr(reproduce, "SHIPPED", tmp_path / "shipped")
    (tmp_path / "out" / "data").rename(tmp_path / "data")  # where the shipped config says: gone
    res = CliRunner().invoke(app, ["reproduce", "--preset", "smoke", "--seeds", "2",
                                   "--ablations", "none", "--out", str(tmp_path / "again"),
                                   "--data", str(tmp_path / "data")])
    assert res.exit_code == 0, res.output
    assert res.output.count("copied the shipped run") == len(TRAINABLE)
    for method in TRAINABLE:
        first, again = (tmp_path / d / method for d in ("out", "again"))
        assert read_json(again / "seed0" / "test_metrics.json", "") == read_json(
            first / "seed0" / "test_metrics.json", "")
        assert (again / "seed1" / "log.jsonl").is_file()  # trained, not copied
        assert not (again / "seed0" / "log.jsonl").is_file()
    budget = {b["stage"]: b["status"] for b in json.loads(
        (tmp_path / "again" / "report" / "results.json").read_text())["budget"]}
    copies = {n for n, status in budget.items() if "a copy of the shipped" in status}
    assert copies == {"pretrain detector", *(f"train {m} seed0" for m in TRAINABLE)}, budget
    assert f"--data {tmp_path / 'data'}" in (tmp_path / "again" / "report" /
                                           "report.md").read_text()


def test_reproduce_trains_the_frames_rows_for_every_frames_seed(tmp_path: Path) -> None:
    """--frames-seeds 2: each row of Table 4 trained and scored for seeds 0 and 1, their
    gains taken over both, the main rows left at one seed."""
    out = tmp_path / "out"
    res = CliRunner().invoke(app, ["reproduce", "--preset", "smoke", "--ablations", "frames",
                                   "--frames-seeds", "2", "--out", str(out)])
    assert res.exit_code == 0, res.output
    results = json.loads((out / "report" / "results.json").read_text())
    assert {row: s["seeds"] for row, s in results["summary"]["frames"].items()} == {
        **{f"{m} (3 frames)": 1 for m in ("interactron", "multi-frame")},
        **{f"{m} ({n} frames, 2 tasks)": 2 for m in ("interactron", "multi-frame")
           for n in (3, 4)}}
    for m in ("interactron", "multi-frame"):
        weights = [(out / "ablations" / "frames4-2tasks" / m / f"seed{s}" /
                    "model.safetensors").read_bytes() for s in (0, 1)]
        assert weights[0] != weights[1], m  # two trainings, not one run scored twice
        assert read_json(out / "ablations" / "frames4-2tasks" / m / "seed1" / "meta.json",
                         "")["tasks_trained_on"] == 2
        assert results["frames_gains"]["test"][f"{m} (4 frames, 2 tasks)"]["seeds"] == 2
    text = (out / "report" / "report.md").read_text()
    assert "--frames-seeds 2" in text  # the report's command says how to get it again


def test_reproduce_help_names_every_ablation() -> None:
    res = CliRunner().invoke(app, ["reproduce", "--help"], env={"COLUMNS": "200"})
    assert res.exit_code == 0, res.output
    text = " ".join(res.output.replace("│", " ").split())
    assert all(name in text for name in ABLATIONS), [n for n in ABLATIONS if n not in text]


def test_every_ablation_is_one_object_of_its_own_module() -> None:
    assert sorted(REGISTRY) == sorted(ABLATIONS) and len(REGISTRY) == len(ABLATIONS)
    assert all(a.name == name for name, a in REGISTRY.items())
    assert len({id(a) for a in REGISTRY.values()}) == len(REGISTRY)
    for name, ablation in REGISTRY.items():  # one file an ablation, named after it
        module = importlib.import_module(f"interactron.ablations.{name.replace('-', '_')}")
        assert module.ABLATION is ablation, name


def test_reproduce_refuses_an_unknown_ablation_in_one_line(tmp_path: Path) -> None:
    res = CliRunner().invoke(app, ["reproduce", "--preset", "smoke", "--out",
                                   str(tmp_path / "out"), "--ablations", "tent,bogus"])
    assert res.exit_code == 2, res.output
    line = res.output.strip()
    assert "\n" not in line and "unknown ablation 'bogus'" in line, line
    assert all(name in line for name in ABLATIONS), line  # the choices
    assert not (tmp_path / "out").exists()


@pytest.mark.parametrize("flags, says", [
    (["--frames", "3"], "must exceed the preset's 3"), (["--frames", "5,x"], "as integers"),
    (["--ablations", "frames", "--frames-tasks", "0", "--frames-seeds", "2"], "--seeds 2")])
def test_reproduce_refuses_bad_frames_in_one_line(tmp_path: Path, flags: list[str],
                                                  says: str) -> None:
    res = CliRunner().invoke(app, ["reproduce", "--preset", "smoke", "--out",
                                   str(tmp_path / "out"), *flags])
    assert res.exit_code == 2 and says in res.output, res.output
    assert not (tmp_path / "out").exists()  # refused before anything was written


def test_budget_keeps_the_records_of_stages_run_beside_it(tmp_path: Path) -> None:
    # budgets of three processes on one study (a stage run by hand beside the study): each save
    # must keep the others' records, where a save of its own stale copy would drop them
    a, b, c = (reproduce.Budget(tmp_path) for _ in range(3))
    a.run("stage a", "ka", lambda: False, lambda: None, echo=lambda line: None)
    b.run("stage b", "kb", lambda: False, lambda: None, echo=lambda line: None)
    a.run("stage c", "kc", lambda: False, lambda: None, echo=lambda line: None)
    on_disk = read_json(tmp_path / "stages.json", "")
    assert {n: r["key"] for n, r in on_disk.items()} == {"stage a": "ka", "stage b": "kb",
                                                         "stage c": "kc"}
    assert reproduce.Budget(tmp_path).stages["stage b"]["made"] != "before"
    # a stage another process finished since this budget was read keeps that process's record
    c.run("stage b", "kb", lambda: True, lambda: None, echo=lambda line: None)
    assert read_json(tmp_path / "stages.json", "")["stage b"] == on_disk["stage b"]
