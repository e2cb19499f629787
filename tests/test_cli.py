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
