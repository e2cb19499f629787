"""Bad input through the command line and the Python API: one line that names the fix."""

import json
import shutil
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from interactron.cli import app
from interactron.data.collect import collect
from interactron.data.store import unit_path

from .conftest import SMOKE, smoke_config, train_overrides
from .test_methods import tiny_method

runner = CliRunner()


def _one_error_line(args: list[str]) -> str:
    res = runner.invoke(app, [str(a) for a in args])
    errors = [ln for ln in res.output.splitlines() if ln.startswith("error:")]
    assert res.exit_code == 2 and len(errors) == 1 and "Traceback" not in res.output, (
        args, res.output)
    return errors[0]


def test_a_store_that_does_not_fit_the_run(smoke_store: Path, smoke_detector: Path,
                                           tmp_path: Path) -> None:
    # a real store at another resolution, without training tasks
    other = tmp_path / "other"
    collect(smoke_config("sim.image_size=48", "collect.n_train_tasks=0",
                         "collect.n_pretrain_frames=4", "collect.n_test_tasks=1"), other,
            workers=0, progress=False)
    sets = [x for o in train_overrides(other, smoke_detector, tmp_path) for x in ("--set", o)]
    assert "has no training tasks; collect one with collect.n_train_tasks > 0" in \
        _one_error_line(["train", "--method", "multi-frame", "-c", SMOKE, *sets])
    assert "has 48 px frames but the checkpoint was trained at 64 px" in _one_error_line(
        ["evaluate", "--checkpoint", smoke_detector, "--store", other])
    assert "was collected with another config: collect.n_pretrain_frames is 4 in the store " \
        "but 12 in the config" in _one_error_line(["pretrain", "-c", SMOKE, "--store", other,
                                                   "--out", tmp_path / "det"])


def test_a_damaged_store(smoke_store: Path, smoke_detector: Path, tmp_path: Path) -> None:
    damaged = tmp_path / "damaged"
    shutil.copytree(smoke_store, damaged)
    unit = unit_path(damaged, "test", 1)
    unit.write_bytes(unit.read_bytes()[: unit.stat().st_size // 2])  # truncated
    line = _one_error_line(["show", damaged, "--index", "1", "--out", tmp_path / "x.png"])
    assert "task_00001.h5 is damaged" in line and "rerun the same `interactron collect`" in line
    (damaged / "manifest.json").unlink()
    again = ["collect", "-c", SMOKE, "--out", damaged, "--workers", "0"]
    assert "task_00001.h5 is damaged" in _one_error_line(again), "no manifest over a bad unit"
    unit.unlink()  # as the message says: then the rerun renders it again
    res = runner.invoke(app, [str(a) for a in again])
    assert res.exit_code == 0, res.output
    assert json.loads((damaged / "manifest.json").read_text())["checksums"] == json.loads(
        (smoke_store / "manifest.json").read_text())["checksums"]


def test_a_checkpoint_of_another_architecture_or_class_count(
        smoke_store: Path, smoke_detector: Path, tmp_path: Path) -> None:
    sets = [x for o in train_overrides(smoke_store, smoke_detector, tmp_path)
            for x in ("--set", o)]
    line = _one_error_line(["train", "--method", "multi-frame", "-c", SMOKE, *sets, "--set",
                            "detector.num_queries=4"])
    assert "was pretrained with another detector config" in line
    fewer = tmp_path / "fewer"  # a copy whose meta claims fewer classes than its weights
    shutil.copytree(smoke_detector, fewer, ignore=shutil.ignore_patterns("features"))
    meta = json.loads((fewer / "meta.json").read_text())
    (fewer / "meta.json").write_text(json.dumps({**meta, "categories": meta["categories"][:5]}))
    line = _one_error_line(["evaluate", "--checkpoint", fewer, "--store", smoke_store])
    assert "another class count or size" in line
    bigger = tmp_path / "bigger"  # ... and one whose config names another architecture
    shutil.copytree(smoke_detector, bigger, ignore=shutil.ignore_patterns("features"))
    cfg = (bigger / "config.yaml").read_text()
    (bigger / "config.yaml").write_text(cfg.replace("dec_layers: 2", "dec_layers: 3"))
    line = _one_error_line(["evaluate", "--checkpoint", bigger, "--store", smoke_store])
    assert "does not fit this architecture" in line and "use the config it was trained" in line


def test_a_missing_ai2thor_build(tmp_path: Path) -> None:
    line = _one_error_line(["collect", "-c", SMOKE, "--out", tmp_path / "thor", "--set",
                            "sim.backend=thor", "--set",
                            f"sim.thor_executable={tmp_path / 'no-thor.x86_64'}"])
    assert "no-thor.x86_64' but no such file exists; point it at the AI2-THOR" in line
    try:
        import ai2thor  # noqa: F401
    except ImportError:
        line = _one_error_line(["collect", "-c", SMOKE, "--out", tmp_path / "thor2", "--set",
                                "sim.backend=thor", "--workers", "2"])
        assert 'not installed; install it with `pip install -e ".[thor]"`' in line


@pytest.mark.parametrize(("frames", "message"), [
    ([np.zeros((32, 32, 3), np.uint8)], r"frame 0 has shape \(32, 32, 3\); .*resize to 64x64"),
    ([np.zeros((64, 64, 3), np.float32)], r"frame 0 has dtype float32; frames must be uint8"),
    ([np.zeros((64, 64), np.uint8)], r"frame 0 has shape \(64, 64\)"),
    (np.zeros((64, 64, 3), np.uint8), r"one array .* pass a list of frames"),
    ([], r"got no frames"),
    ([np.zeros((64, 64, 3), np.uint8)] * 4, r"got 4 frames; this model takes at most 3"),
    (["frame.png"], r"frame 0 is a str"),
])
def test_detect_names_the_frames_it_needs(frames: object, message: str) -> None:
    method, _ = tiny_method("interactron")  # 64 px, episodes of 3 frames
    with pytest.raises(ValueError, match=message) as info:
        method.detect(frames)
    assert "\n" not in str(info.value)
    assert len(method.detect([np.zeros((64, 64, 3), np.uint8)] * 3)["scores"]) > 0
