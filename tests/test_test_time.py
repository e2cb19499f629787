"""The hand-designed test-time baselines (TENT, pseudo-labels) and the repeated-frame option."""

from pathlib import Path

import numpy as np
import pytest
import torch
from torch.func import grad

from interactron.checkpoint import CheckpointError
from interactron.methods import load_method
from interactron.methods.tent import query_entropy

from .test_methods import F, tiny_method

ROOT = Path(__file__).resolve().parents[1]

torch.set_num_threads(1)


def test_tent_step_zero_is_the_detector_and_a_step_lowers_every_tasks_entropy() -> None:
    tent, frames = tiny_method("tent", "tent.lr=0.0")
    single, _ = tiny_method("single-frame")
    with torch.no_grad():
        assert torch.equal(tent.predict(frames)["logits"], single.predict(frames)["logits"])
    norms = tent.norms()
    assert norms and all(".norm" in k and k.startswith("decoder.") for k in norms)
    for i in range(frames.memory.shape[0]):
        mem, ref = frames.memory[i], frames.ref[i]
        g = grad(tent.entropy)(norms, mem, ref)
        after = {k: v - 1e-2 * g[k] for k, v in norms.items()}
        assert tent.entropy(after, mem, ref) < tent.entropy(norms, mem, ref)
    stepping, _ = tiny_method("tent", "tent.lr=1.0")
    with torch.no_grad():
        assert not torch.equal(stepping.predict(frames)["logits"],
                               single.predict(frames)["logits"])


def test_query_entropy_is_zero_for_certain_and_log_c_for_uniform_queries() -> None:
    certain = torch.tensor([[50.0, 0.0, 0.0]])
    assert query_entropy(certain) < 1e-6
    assert torch.isclose(query_entropy(torch.zeros(4, 3)), torch.log(torch.tensor(3.0)))


def test_pseudo_label_step_lowers_its_loss_and_without_confident_labels_suppresses() -> None:
    pl, frames = tiny_method("multi-frame-pseudo-label", "pseudo_label.lr=0.0")
    mf, _ = tiny_method("multi-frame")
    with torch.no_grad():
        assert torch.equal(pl.predict(frames)["logits"], mf.predict(frames)["logits"])
    theta = {k: v.detach() for k, v in pl.theta().items()}
    for i in range(frames.memory.shape[0]):
        mem, ref = frames.memory[i], frames.ref[i]
        g = grad(pl.pseudo_loss)(theta, mem, ref)
        after = {k: v - 1e-2 * g[k] for k, v in theta.items()}
        assert pl.pseudo_loss(after, mem, ref) < pl.pseudo_loss(theta, mem, ref)
    # no detection is confident enough to be a label: the step pushes every query to background
    none, _ = tiny_method("multi-frame-pseudo-label", "pseudo_label.threshold=1.0",
                          "pseudo_label.lr=1.0")
    with torch.no_grad():
        before = mf.predict(frames)["logits"].sigmoid().max(-1).values
        assert before.max() < 1.0, "no detection may reach the threshold"
        after = none.predict(frames)["logits"].sigmoid().max(-1).values
    assert (after < before).float().mean() > 0.9


def test_repeated_first_frame_walks_nowhere() -> None:
    method, _ = tiny_method("interactron-rand", "adapt.repeat_first_frame=true")
    tree = np.arange(1, 1 + 4 * 30).reshape(30, 4) % 30
    assert method.trajectory(tree, F - 1, np.random.default_rng(0)) == [0] * F
    moving, _ = tiny_method("interactron-rand")
    walks = [moving.trajectory(tree, F - 1, np.random.default_rng(s)) for s in range(5)]
    assert any(w != [0] * F for w in walks)


def test_a_test_time_baseline_refuses_the_wrong_checkpoint(smoke_detector: Path) -> None:
    assert load_method(smoke_detector, "tent").name == "tent"
    with pytest.raises(CheckpointError, match="adapts a multi-frame checkpoint"):
        load_method(smoke_detector, "multi-frame-pseudo-label")


def test_an_exported_checkpoint_detects_like_the_original(smoke_store: Path, smoke_detector: Path,
                                                          tmp_path: Path) -> None:
    """export: exact without float16, within float16 rounding with it; the method file holds
    only what differs from the detector; a missing or other detector is refused in one line."""
    from safetensors.torch import load_file

    from interactron.checkpoint import export_checkpoint
    from interactron.data.store import Store
    from interactron.train import train

    from .conftest import smoke_config, train_overrides

    cfg = smoke_config(*train_overrides(smoke_store, smoke_detector, tmp_path / "runs"),
                       "train.epochs=1")
    run = tmp_path / "run"
    train(cfg, "interactron", run, progress=False)
    det = export_checkpoint(smoke_detector, tmp_path / "ship" / "detector", half=False)
    exact = export_checkpoint(run, tmp_path / "ship" / "exact", det, half=False)
    small = export_checkpoint(run, tmp_path / "ship" / "interactron", det)
    stored = load_file(str(small / "model.safetensors"))
    assert all(k.startswith(("supervisor.", "detector.head.")) for k in stored)
    assert "cost_table" not in stored and len(stored) < len(load_file(str(run /
                                                                           "model.safetensors")))
    store = Store(smoke_store)
    images = [store.task("test", 0).frame(s).rgb for s in (0, 1, 2)]
    ref = load_method(run).detect(images)
    got = load_method(exact).detect(images)
    assert torch.equal(ref["boxes"], got["boxes"]) and torch.equal(ref["scores"], got["scores"])
    half = load_method(small).detect(images)
    assert torch.allclose(ref["scores"], half["scores"], atol=2e-2)
    # exported again against a copy of the detector elsewhere (as reproduce adopts a shipped
    # run): what the first export left out stays optional, and it detects bit for bit alike
    moved = export_checkpoint(det, tmp_path / "study" / "detector", half=False)
    again = export_checkpoint(small, tmp_path / "study" / "interactron" / "seed0", moved)
    twice = load_method(again).detect(images)
    assert torch.equal(half["boxes"], twice["boxes"]) and torch.equal(half["scores"],
                                                                      twice["scores"])
    (det / "model.safetensors").rename(det / "gone.safetensors")
    with pytest.raises(CheckpointError, match="keep the two directories side by side"):
        load_method(small)


def test_an_export_with_a_presets_paths_keeps_the_run_and_its_key(
        finished_run: Path, smoke_detector: Path, tmp_path: Path) -> None:
    """export --paths-of: the copy names the preset's store, outputs and threads, not the
    training machine's, and is the same run to reproduce (same stage key, same weights)."""
    from typer.testing import CliRunner

    from interactron.checkpoint import read_checkpoint
    from interactron.cli import app
    from interactron.config import load_config
    from interactron.reproduce import run_key

    preset = ROOT / "configs" / "smoke.yaml"
    det, run = tmp_path / "detector", tmp_path / "multi-frame"
    for args in (["--checkpoint", str(smoke_detector), "--out", str(det), "--no-half"],
                 ["--checkpoint", str(finished_run), "--out", str(run), "--base", str(det)]):
        res = CliRunner().invoke(app, ["export", *args, "--paths-of", str(preset)])
        assert res.exit_code == 0, res.output
    want = load_config(preset)
    det_cfg, run_cfg = read_checkpoint(det)[1], read_checkpoint(run)[1]
    assert read_checkpoint(finished_run)[1].store != want.store  # the fixture's own paths
    assert (det_cfg.store, det_cfg.pretrain.out, det_cfg.train.threads) == (
        want.store, want.pretrain.out, want.train.threads)
    assert (run_cfg.store, run_cfg.train.out, run_cfg.train.detector) == (
        want.store, want.train.out, str(det))
    assert run_key(run, "multi-frame", finished=False) == run_key(finished_run, "multi-frame")


def test_evaluate_runs_a_test_time_baseline_from_the_cli(smoke_store: Path, smoke_detector: Path,
                                                         tmp_path: Path) -> None:
    import json

    from typer.testing import CliRunner

    from interactron.cli import app

    out = tmp_path / "tent.json"
    res = CliRunner().invoke(app, ["evaluate", "--checkpoint", str(smoke_detector), "--method",
                                   "tent", "--store", str(smoke_store), "--out", str(out)])
    assert res.exit_code == 0, res.output
    assert json.loads(out.read_text())["method"] == "tent"
    res = CliRunner().invoke(app, ["evaluate", "--checkpoint", str(smoke_detector), "--method",
                                   "multi-frame-pseudo-label", "--store", str(smoke_store)])
    assert res.exit_code == 2 and "adapts a multi-frame checkpoint" in res.output
