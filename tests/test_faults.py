"""Faults with real injection: a full disk (file-size limit) and an unusable output path."""

import json
import os
import resource
import signal
import subprocess
import sys
from pathlib import Path

from typer.testing import CliRunner

from interactron.checkpoint import read_state
from interactron.cli import app

from .conftest import ROOT, SMOKE, smoke_config, train_overrides

FILE_LIMIT = 256 * 1024  # bytes: above a log line, below the smoke run's 2 MB state.pt
runner = CliRunner()


def _file_size_limit() -> None:
    """In the child: writes past FILE_LIMIT fail with EFBIG (SIGXFSZ ignored), as on a full
    disk; an ignored signal stays ignored across exec."""
    signal.signal(signal.SIGXFSZ, signal.SIG_IGN)
    resource.setrlimit(resource.RLIMIT_FSIZE, (FILE_LIMIT, FILE_LIMIT))


def _one_error_line(output: str) -> str:
    errors = [ln for ln in output.splitlines() if ln.startswith("error:")]
    assert len(errors) == 1 and "Traceback" not in output, output
    return errors[0]


def test_a_full_disk_stops_training_in_one_line_and_keeps_the_checkpoint(
        smoke_store: Path, smoke_detector: Path, tmp_path: Path) -> None:
    from interactron.methods import load_method
    from interactron.train import train

    over = [*train_overrides(smoke_store, smoke_detector, tmp_path), "train.eval_every=0"]
    run = tmp_path / "run"
    train(smoke_config(*over), "interactron", run, max_steps=2, progress=False)
    before = {p.name: p.read_bytes() for p in run.iterdir() if p.is_file() and p.suffix in (
        ".pt", ".safetensors", ".yaml")}
    assert len(before["state.pt"]) > FILE_LIMIT, "the limit must cut the next checkpoint"
    cmd = [sys.executable, "-m", "interactron", "train", "--method", "interactron", "-c",
           str(SMOKE), "--out", str(run), *[x for o in over for x in ("--set", o)]]
    env = {**os.environ, "OMP_NUM_THREADS": "1", "PYTHONPATH": str(ROOT / "src"),
           "PYTHONDONTWRITEBYTECODE": "1"}
    res = subprocess.run(cmd, capture_output=True, text=True, env=env, timeout=300,
                         preexec_fn=_file_size_limit)
    assert res.returncode == 2, res.stderr[-2000:]
    line = _one_error_line(res.stderr)
    assert "File too large" in line and f"under {run} " in line and "free disk space" in line
    assert not [p.name for p in run.iterdir() if p.name.endswith(".tmp")], "no temp left"
    after = {name: (run / name).read_bytes() for name in before}
    assert after == before, "the last whole checkpoint is untouched"
    state = read_state(run / "state.pt")
    assert state["step"] == 2 and json.loads((run / "meta.json").read_text())["step"] == 2
    assert load_method(run).cost_table.isnan().sum() < load_method(run).cost_table.numel()
    train(smoke_config(*over), "interactron", run, max_steps=3, progress=False)  # resumes
    assert read_state(run / "state.pt")["step"] == 3


def test_an_output_under_a_regular_file_is_one_line(smoke_store: Path, smoke_detector: Path,
                                                     tmp_path: Path) -> None:
    blocker = tmp_path / "a_file"
    blocker.write_text("not a directory")
    sets = [x for o in train_overrides(smoke_store, smoke_detector, tmp_path)
            for x in ("--set", o)]
    for args in (["train", "--method", "multi-frame", "-c", str(SMOKE), *sets],
                 ["collect", "-c", str(SMOKE), "--workers", "0"],
                 ["pretrain", "-c", str(SMOKE), "--store", str(smoke_store)]):
        res = runner.invoke(app, [*args, "--out", str(blocker / "out")])
        assert res.exit_code == 2, (args, res.output)
        line = _one_error_line(res.output)
        assert f"cannot write to {blocker / 'out'}" in line and "choose an output" in line, line


def test_a_full_disk_stops_collect_in_one_line_and_the_rerun_finishes_it(
        smoke_store: Path, tmp_path: Path) -> None:
    """Under a file-size limit below a unit's size, with and without worker processes."""
    clean = json.loads((smoke_store / "manifest.json").read_text())["checksums"]
    limit = min(p.stat().st_size for p in smoke_store.rglob("*.h5")) - 1
    for workers in (0, 2):
        root = tmp_path / f"store{workers}"
        cmd = [sys.executable, "-m", "interactron", "collect", "-c", str(SMOKE), "--out",
               str(root), "--workers", str(workers)]
        env = {**os.environ, "OMP_NUM_THREADS": "1", "PYTHONPATH": str(ROOT / "src")}
        res = subprocess.run(cmd, capture_output=True, text=True, env=env, timeout=300,
                             preexec_fn=lambda: _limit(limit))
        assert res.returncode == 2, res.stderr[-2000:]
        line = _one_error_line(res.stderr)
        assert "File too large" in line and "free disk space" in line, line
        assert not (root / "manifest.json").exists() and not list(root.rglob("*.tmp"))
        res = subprocess.run(cmd, capture_output=True, text=True, env=env, timeout=300)
        assert res.returncode == 0, res.stderr[-2000:]
        assert json.loads((root / "manifest.json").read_text())["checksums"] == clean


def _limit(size: int) -> None:
    signal.signal(signal.SIGXFSZ, signal.SIG_IGN)
    resource.setrlimit(resource.RLIMIT_FSIZE, (size, size))


def test_a_full_disk_while_caching_features_names_the_cache_folder(
        smoke_store: Path, smoke_detector: Path, tmp_path: Path) -> None:
    import shutil

    det = tmp_path / "det"
    shutil.copytree(smoke_detector, det, ignore=shutil.ignore_patterns("features"))
    cmd = [sys.executable, "-m", "interactron", "cache", "-c", str(SMOKE), "--detector",
           str(det), "--split", "test", "--set", f"store={smoke_store}"]
    env = {**os.environ, "OMP_NUM_THREADS": "1", "PYTHONPATH": str(ROOT / "src")}
    res = subprocess.run(cmd, capture_output=True, text=True, env=env, timeout=300,
                         preexec_fn=lambda: _limit(20_000))  # below the test split's memory
    assert res.returncode == 2, res.stderr[-2000:]
    line = _one_error_line(res.stderr)
    folder = next((det / "features").glob("*/test.partial"))
    assert line.startswith(f"error: cannot write {folder}: File too large; free disk space") \
        and f"under {folder} " in line, line
