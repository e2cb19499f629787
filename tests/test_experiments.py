"""The experiments package: one result form that round-trips and refuses what is not one,
shared flags, one entry point, the levers table of the findings page made from its result,
and the frame-0 gradients only experiments read."""

from __future__ import annotations

import json
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch

from interactron.experiments import EXPERIMENTS, levers, pages, worlds
from interactron.experiments.__main__ import main as run_experiment
from interactron.experiments.flags import out_path, parser
from interactron.experiments.gradients import gradient_cosine, project_out
from interactron.experiments.policy_reach import action_mix, best_fixed_sequence
from interactron.experiments.results import (
    Result,
    gain_rows,
    new_result,
    read_result,
    row,
    write_result,
)

from .conftest import SMOKE, error_line, files_of

ROOT = Path(__file__).resolve().parents[1]


def test_a_result_round_trips_through_its_json(tmp_path: Path) -> None:
    gains = {"AP50": {"gain": 0.012, "lo": -0.003, "hi": 0.025}}
    result = new_result("headroom", ["data/cpu_val"], {"seed": 0},
                        [row("frozen", "cpu_val", "AP50", 0.693), *gain_rows(
                            "oracle", "cpu_val", gains, seconds=3.5)], objects=1284)
    path = write_result(result, tmp_path / "deep" / "r.json")
    back = read_result(path)
    assert back == result
    assert back.command[:3] == ["python", "-m", "interactron.experiments.headroom"]
    assert back.config_digest == new_result("x", [], {"seed": 0}).config_digest != \
        new_result("x", [], {"seed": 1}).config_digest
    gain = back.rows[1]
    assert (gain["metric"], gain["seconds"]) == ("AP50 gain", 3.5)
    assert gain["value"] == pytest.approx(1.2) and gain["ci_low"] == pytest.approx(-0.3)
    assert back.rows[0]["ci_low"] is None and back.extra == {"objects": 1284}


def test_what_is_not_a_result_is_refused_naming_what_lacks(tmp_path: Path) -> None:
    path = tmp_path / "old.json"
    path.write_text(json.dumps({"store": "data/cpu_val", "rows": []}))
    with pytest.raises(ValueError, match="no experiment, command, commit"):
        read_result(path)
    good = json.loads(Result("e", [], "c", None, [], [row("a", "val", "AP50", 1.0)]).to_json())
    del good["rows"][0]["set"]
    path.write_text(json.dumps(good))
    with pytest.raises(ValueError, match="row 0 lacks set"):
        read_result(path)


def test_the_shared_flags_take_one_spelling_and_their_own_defaults(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.chdir(tmp_path)  # the default result folder is made where out_path checks it
    ap = parser("view_ceiling", "Title line\ncontinued.\n\nMore.", "store", "tasks", "run",
                "out", tasks=200, run=...)
    args = ap.parse_args(["--run", "a", "b"])
    assert (args.store, args.tasks, args.run, args.experiment) == (
        "data/cpu_val", 200, ["a", "b"], "view_ceiling")
    assert ap.description == "Title line continued."
    with pytest.raises(SystemExit):
        ap.parse_args([])  # --run was made required
    with pytest.raises(ValueError, match="does not take: tasks"):
        parser("x", "Doc.", "store", tasks=200)  # a default for a flag not taken
    assert out_path(args, "data/cpu_val") == Path("runs/experiments/view-ceiling/cpu_val.json")
    assert out_path(ap.parse_args(["--run", "a", "--findings"]), "data/cpu_val") == Path(
        "docs/results/view-ceiling/cpu_val.json")  # the findings' copy: only when asked
    assert out_path(ap.parse_args(["--run", "a", "--out", "x/y.json"]), "s") == Path("x/y.json")


def test_the_action_mix_shows_a_collapse_and_the_best_fixed_sequence_sums_over_tasks() -> None:
    walks = [(0, 2, 3, 1), (0, 2, 3, 1), (3, 3, 0, 0)]
    assert action_mix(walks) == (2, {"MoveAhead": 4, "MoveBack": 2, "RotateLeft": 2,
                                     "RotateRight": 4})
    assert action_mix([(1, 1, 1, 1)] * 200) == (1, {"MoveAhead": 0, "MoveBack": 800,
                                                    "RotateLeft": 0, "RotateRight": 0})

    # trajectory 2 is no task's best, but reaches the most misses over both tasks together
    per_traj = [np.array([[3, 0, 2], [0, 0, 0]]), np.array([[0, 3, 2], [0, 0, 0]])]
    assert best_fixed_sequence(per_traj) == 2


def test_seed_gains_refuses_a_stores_list_that_is_not_three_sets_of_scenes() -> None:
    res = subprocess.run([sys.executable, "-m", "interactron.experiments", "seed_gains",
                          "--run", "r0", "--stores", "data/local_val,data/local"],
                         capture_output=True, text=True)
    assert res.returncode == 2 and "--stores: give 3 stores" in res.stderr.splitlines()[-1]


def test_the_entry_point_lists_and_refuses_unknown_experiments(capsys) -> None:
    assert run_experiment(["--help"]) == 0
    listing = capsys.readouterr().out
    assert all(name in listing for name in EXPERIMENTS)
    assert run_experiment(["no-such"]) == 2
    assert "no experiment 'no-such'" in capsys.readouterr().err
    for name in EXPERIMENTS:  # each one is a module of the package with a main
        assert (ROOT / "src" / "interactron" / "experiments" / f"{name}.py").is_file(), name


def test_the_findings_levers_table_is_made_from_its_result() -> None:
    result = read_result(levers.LEVERS if levers.LEVERS.is_absolute()
                         else ROOT / levers.LEVERS)
    made = levers.table(result)
    page = (ROOT / "docs" / "findings.md").read_text()
    assert levers.page_table(page) == made, \
        "run `python -m interactron.experiments levers --write docs/findings.md`"
    names = list(dict.fromkeys(r["name"] for r in result.rows))
    assert len(made.splitlines()) == 2 + len(names) and len(names) >= 30
    for r in result.rows:  # every lever on every set, with the commit it was measured at
        assert len(r["commit"]) == 7 and r["set"] in levers.SETS
    assert len(result.rows) == 2 * len(levers.SETS) * len(names)
    assert "| the paper's form (shipped) | 0.696, +0.3 [−0.3, +1.0] |" in made
    assert "**+0.8 [+0.1, +1.6]**" in made  # the view prior's three seeds: clear of 0


def test_the_table_is_written_between_the_markers_and_nowhere_else() -> None:
    page = f"# T\n\nbefore\n\n{levers.BEGIN}\nold table\n{levers.END}\n\nafter\n"
    new = pages.with_between(page, levers.BEGIN, levers.END, "| new |\n")
    assert new == f"# T\n\nbefore\n\n{levers.BEGIN}\n| new |\n{levers.END}\n\nafter\n"
    assert levers.page_table(new) == "| new |\n"
    with pytest.raises(ValueError, match="no table"):
        pages.with_between("# no markers\n", levers.BEGIN, levers.END, "| new |\n")


def test_the_levers_command_writes_the_page_it_is_given(tmp_path: Path) -> None:
    page = tmp_path / "page.md"
    page.write_text(f"x\n{levers.BEGIN}\n{levers.END}\ny\n")
    res = subprocess.run([sys.executable, "-m", "interactron.experiments", "levers", "--result",
                          str(ROOT / "docs" / "results" / "levers" / "levers.json"), "--write",
                          str(page)], capture_output=True, text=True)
    assert res.returncode == 0, res.stderr
    assert levers.page_table(page.read_text()) == levers.page_table(
        (ROOT / "docs" / "findings.md").read_text())


def test_cosine_and_projection_are_per_task() -> None:
    a = {"w": torch.tensor([[1.0, 0.0], [1.0, 1.0]]), "b": torch.zeros(2, 1)}
    d = {"w": torch.tensor([[1.0, 0.0], [0.0, 2.0]]), "b": torch.zeros(2, 1)}
    torch.testing.assert_close(gradient_cosine(a, d), torch.tensor([1.0, 2 ** -0.5]))
    rest = project_out(a, d)
    torch.testing.assert_close(rest["w"], torch.tensor([[0.0, 0.0], [1.0, 0.0]]))
    torch.testing.assert_close(gradient_cosine(rest, d), torch.tensor([0.0, 0.0]))


def test_the_parts_of_the_detection_gradient_add_up_to_it(smoke_store: Path,
                                                          smoke_detector: Path) -> None:
    from interactron.data.features import build_cache
    from interactron.data.store import Store
    from interactron.experiments.gradients import PARTS, detection_gradients
    from interactron.methods import load_method

    det = load_method(smoke_detector)
    cache = build_cache(det.detector, smoke_detector, Store(smoke_store), "test", "float32")
    frames = cache.gather([0, 1], [[0], [0]])
    whole = detection_gradients(det, frames)
    parts = [detection_gradients(det, frames, p) for p in PARTS]
    for k, v in whole.items():
        assert v.shape[0] == 2
        torch.testing.assert_close(sum(p[k] for p in parts), v, atol=1e-5, rtol=1e-4)
    assert any(p[k].abs().sum() > 0 for p in parts for k in p)


def test_a_more_scenes_row_names_its_method_stores_and_options() -> None:
    from interactron.experiments.more_scenes import parse

    assert parse("ir-300-prior-s1") == ("interactron-rand", ["data/cpu_more", "data/cpu_more2"],
                                        ["options.view_prior=0.1", "seed=1"])
    assert parse("i-200-reach") == ("interactron", ["data/cpu_more"],
                                    ["options.trajectory_cost=reach"])
    for bad in ("mf-200-prior", "ir-200-reach", "x-200", "ir-150", "ir-300-s"):
        with pytest.raises(ValueError, match="rows are M-K"):
            parse(bad)


def test_a_kept_evaluation_is_read_into_rows_not_rescored(tmp_path: Path) -> None:
    from interactron.experiments.scenes import evaluate_against, scene_store

    kept = tmp_path / "run.test.json"
    gain = {m: {"gain": 0.01, "lo": -0.002, "hi": 0.02} for m in ("AP", "AP50", "AP75")}
    kept.write_text(json.dumps({"AP50": 0.7, "against": {"method": "single-frame",
                                                          "gain": gain}}))
    metrics, rows = evaluate_against("runs/x/run", "test", "checkpoints/cpu/detector", kept,
                                     name="lever")
    assert metrics["AP50"] == 0.7 and [r["metric"] for r in rows] == [
        "AP50", "AP gain", "AP50 gain", "AP75 gain"]
    assert rows[0]["name"] == "lever" and rows[2]["value"] == pytest.approx(1.0)
    assert rows[2]["name"].startswith("lever over single-frame")
    with pytest.raises(SystemExit, match="val, holdout or test"):
        scene_store("train")


def test_the_findings_worlds_table_is_made_from_the_gate_results() -> None:
    made = worlds.table(ROOT / "docs" / "results" / "gate")
    page = (ROOT / "docs" / "findings.md").read_text()
    assert pages.between(page, worlds.BEGIN, worlds.END) == made, \
        "run `python -m interactron.experiments worlds --write docs/findings.md`"
    rows = made.splitlines()[2:]
    assert len(rows) == len(worlds.WORLDS) >= 4  # every world tried keeps its row
    assert rows[0].startswith("| shared | ") and "0.693 ✗" in rows[0]  # today's world fails


FINDINGS_MAX_LINES = 200  # a page of findings; the detail behind them is the notebook's


def test_the_findings_page_is_short_and_its_links_and_the_notebooks_resolve() -> None:
    import re

    docs = ROOT / "docs"
    findings = docs / "findings.md"
    assert len(findings.read_text().splitlines()) <= FINDINGS_MAX_LINES, \
        "move the dated detail to docs/notebook/README.md"
    assert "](notebook/README.md" in findings.read_text()
    for page in [findings, *sorted((docs / "notebook").glob("*.md"))]:
        for target in re.findall(r"\]\(([^)\s]+)\)", page.read_text()):
            path = target.partition("#")[0]
            if path and not re.match(r"[a-z]+:", path):
                assert (page.parent / path).exists(), f"{page.name}: {target}"


def _refused(argv: list[str], capsys: pytest.CaptureFixture[str]) -> str:
    """The one line an experiment that must fail ends with (exit 2, no traceback)."""
    code = run_experiment(argv)
    return error_line(code, capsys.readouterr().err)


def test_an_experiments_out_goes_through_the_commands_output_check(
        smoke_store: Path, smoke_detector: Path, tmp_path: Path,
        capsys: pytest.CaptureFixture[str]) -> None:
    det, other = tmp_path / "detector", tmp_path / "other"
    shutil.copytree(smoke_detector, det)
    shutil.copytree(smoke_detector, other)
    before = files_of(det)
    reach = ["policy_reach", "--store", str(smoke_store), "--detector", str(det), "--out"]
    line = _refused([*reach, str(det / "meta.json")], capsys)
    assert "own input (--detector" in line and "choose another --out" in line
    line = _refused([*reach, str(other / "meta.json")], capsys)
    assert "holds a run" in line and files_of(other) == before  # a pretraining run
    config = tmp_path / "smoke.yaml"
    shutil.copy(SMOKE, config)
    line = _refused(["headroom", "--config", str(config), "--store", str(smoke_store),
                     "--detector", str(det), "--out", str(config)], capsys)
    assert "own input (--config" in line
    assert files_of(det) == before and config.read_bytes() == SMOKE.read_bytes()


def test_an_unknown_part_a_missing_store_and_a_damaged_checkpoint_are_one_line(
        smoke_store: Path, smoke_detector: Path, tmp_path: Path,
        capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "r.json"
    line = _refused(["headroom", "--parts", "oracle,bogus", "--store", str(smoke_store),
                     "--detector", str(smoke_detector), "--out", str(out)], capsys)
    assert "--parts: no part 'bogus'" in line and not out.exists()
    line = _refused(["gate", "--store", str(tmp_path / "nonexist"), "--detector",
                     str(smoke_detector), "--skip-views", "--out", str(out)], capsys)
    assert "no store at" in line
    det = tmp_path / "detector"
    shutil.copytree(smoke_detector, det)
    weights = bytearray((det / "model.safetensors").read_bytes())
    weights[-10] ^= 1
    (det / "model.safetensors").write_bytes(bytes(weights))
    line = _refused(["gate", "--store", str(smoke_store), "--detector", str(det),
                     "--skip-views", "--out", str(out)], capsys)
    assert "model.safetensors is damaged" in line and not out.exists()
