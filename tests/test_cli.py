import re
from pathlib import Path

from PIL import Image
from typer.testing import CliRunner

from interactron.cli import app

from .conftest import SMOKE

runner = CliRunner()


def test_help_lists_commands() -> None:
    result = runner.invoke(app, ["--help"])
    assert result.exit_code == 0
    assert "collect" in result.output and "show" in result.output


def test_help_at_80_columns_cuts_no_word() -> None:
    """A pipe gets 80 columns; a path or method name longer than the help column folds onto
    the next line, whole, instead of ending in "…"."""
    for command in [c.name or c.callback.__name__.replace("_", "-")
                    for c in app.registered_commands]:
        result = runner.invoke(app, [command, "--help"], env={"COLUMNS": "80"})
        assert result.exit_code == 0, (command, result.output)
        assert "…" not in result.output, (command, result.output)
    result = runner.invoke(app, ["evaluate", "--help"], env={"COLUMNS": "80"})
    flat = re.sub(r"[\s│]", "", result.output)
    assert "multi-frame-pseudo-label" in flat  # folded, every letter kept


def test_collect_rerun_is_a_no_op(smoke_store: Path) -> None:
    before = {p: p.stat().st_mtime_ns for p in smoke_store.rglob("*.h5")}
    result = runner.invoke(app, ["collect", "-c", str(SMOKE), "--out", str(smoke_store),
                                 "--workers", "0"])
    assert result.exit_code == 0, result.output
    assert "2 test tasks" in result.output
    assert {p: p.stat().st_mtime_ns for p in smoke_store.rglob("*.h5")} == before


def test_show_draws_a_sheet(smoke_store: Path, tmp_path: Path) -> None:
    out = tmp_path / "sheet.png"
    result = runner.invoke(app, ["show", str(smoke_store), "--split", "test", "--index", "1",
                                 "--max-frames", "6", "--columns", "3", "--out", str(out)])
    assert result.exit_code == 0, result.output
    with Image.open(out) as im:  # 3 x 2 tiles of 64 px frames drawn at 2x, plus a title bar
        assert im.size == (3 * 128, 2 * 128 + 16)
    traj = tmp_path / "traj.png"
    result = runner.invoke(app, ["show", str(smoke_store), "--trajectory", "2,0", "--out",
                                 str(traj)])
    assert result.exit_code == 0, result.output
    with Image.open(traj) as im:
        assert im.size == (3 * 128, 128 + 16)
    result = runner.invoke(app, ["show", str(smoke_store), "--split", "pretrain", "--out",
                                 str(tmp_path / "p.png"), "--max-frames", "4"])
    assert result.exit_code == 0, result.output


def test_bad_input_gives_one_line_errors(smoke_store: Path, tmp_path: Path) -> None:
    cases = [
        (["show", str(smoke_store), "--split", "val"], "choose pretrain, train or test"),
        (["show", str(smoke_store), "--index", "9"], "out of range: split test has 2 tasks"),
        (["show", str(smoke_store), "--trajectory", "0,0,0"], "longer than the tree"),
        (["show", str(tmp_path / "nothing")], "no store at"),
        (["collect", "--set", "collect.dpth=1", "--out", str(tmp_path / "x")],
         "unknown key 'collect.dpth'"),
    ]
    for args, message in cases:
        result = runner.invoke(app, args)
        assert result.exit_code == 2, (args, result.output)
        lines = [ln for ln in result.output.splitlines() if ln.strip()]
        assert len(lines) == 1 and message in lines[0], (args, result.output)
    assert not (tmp_path / "x").exists()


def test_pretrain_then_evaluate_end_to_end(smoke_store: Path, tmp_path: Path) -> None:
    import json

    run = tmp_path / "det"
    result = runner.invoke(app, ["pretrain", "-c", str(SMOKE), "--store", str(smoke_store),
                                 "--out", str(run)])
    assert result.exit_code == 0, result.output
    assert "AP50" in result.output
    out = tmp_path / "eval" / "single.json"
    result = runner.invoke(app, ["evaluate", "--checkpoint", str(run), "--store",
                                 str(smoke_store), "--out", str(out), "--pictures", "2",
                                 "--threshold", "0.0"])
    assert result.exit_code == 0, result.output
    metrics = json.loads(out.read_text())
    assert set(metrics) >= {"AP", "AP50", "AP75", "APs", "APm", "APl", "per_class"}
    assert 0.0 <= metrics["AP50"] <= 1.0 and len(metrics["per_class"]) == 25
    with Image.open(out.with_suffix(".png")) as im:
        assert im.size == (2 * 128, 2 * 128 + 16)
    log = [json.loads(line) for line in (run / "log.jsonl").read_text().splitlines()]
    assert any("test_AP50" in e for e in log) and any("loss" in e for e in log)
    result = runner.invoke(app, ["evaluate", "--checkpoint", str(tmp_path / "nothing")])
    assert result.exit_code == 2 and "no checkpoint in" in result.output


def test_cache_builds_what_a_run_then_reads(smoke_store: Path, smoke_detector: Path,
                                            tmp_path: Path) -> None:
    """`interactron cache` builds the training caches of the store and of train.extra_stores
    and the test cache, where a run then finds them fresh (nothing is rebuilt, by the run or a
    second `cache`); a split the store lacks is said; a bad --split is one line."""
    import shutil

    from interactron.data.collect import collect
    from interactron.train import prepare

    from .conftest import error_line, smoke_config, train_overrides

    detector = tmp_path / "detector"  # a copy without caches: the command must build them
    shutil.copytree(smoke_detector, detector, ignore=shutil.ignore_patterns("features"))
    more_sets = ["sim.world_seed=1", "collect.n_pretrain_frames=0", "collect.n_train_tasks=2",
                 "collect.n_test_tasks=0"]
    more = tmp_path / "more"
    collect(smoke_config(*more_sets), more, workers=0, progress=False)
    args = ["cache", "-c", str(SMOKE), "--detector", str(detector), "--set",
            f"store={smoke_store}", "--set", f"train.extra_stores=[{more}]"]
    result = runner.invoke(app, args)
    assert result.exit_code == 0, result.output
    said = re.findall(r"(train|test): (\d+) tasks, .* in (\S+)", result.output)
    assert [(s, n) for s, n, _ in said] == [("train", "3"), ("train", "2"), ("test", "2")], (
        result.output)
    built = {d for _, _, d in said}
    assert all(Path(d).parent.parent == detector / "features" for d in built)
    stamps = {p: p.stat().st_mtime_ns for p in (detector / "features").rglob("*") if p.is_file()}
    assert len(stamps) >= 3 * 4

    cfg = smoke_config(*train_overrides(smoke_store, detector, tmp_path),
                       f"train.extra_stores=[{more}]")
    _, _, train_cache, test_cache = prepare(cfg, "multi-frame", progress=False)
    assert {str(c.dir) for c in train_cache.parts} | {str(test_cache.dir)} == built
    assert runner.invoke(app, args).exit_code == 0
    assert {p: p.stat().st_mtime_ns for p in (detector / "features").rglob("*")
            if p.is_file()} == stamps

    result = runner.invoke(app, ["cache", "-c", str(SMOKE), "--detector", str(detector),
                                 "--split", "test", "--set", f"store={more}",
                                 *(a for kv in more_sets for a in ("--set", kv))])
    assert result.exit_code == 0, result.output
    assert "holds no test tasks: nothing to cache" in result.output
    assert not re.search(r"(train|test): \d+ tasks", result.output)
    result = runner.invoke(app, [*args, "--split", "val"])
    assert "choose train or test" in error_line(result.exit_code, result.output)


def test_version_is_printed() -> None:
    from importlib.metadata import version

    from typer.testing import CliRunner

    from interactron.cli import app

    res = CliRunner().invoke(app, ["--version"])
    assert res.exit_code == 0 and res.output.strip() == f"interactron {version('interactron')}"
