"""The training loop both stages run (trainer.fit): it trains, skips a step whose gradient is
not finite, gives up after too many in a row, and stops where it is told."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import pytest
import torch

from interactron.checkpoint import read_meta, read_weights
from interactron.runlog import read_log
from interactron.trainer import Run, TrainingError, fit

from .conftest import smoke_config


class Line:
    """A stage fitting y = 2x + 1 with one linear unit; the steps in ``bad`` (0-based) get
    NaN gradients."""

    grad_clip = 10.0
    max_bad_steps = 2
    remedy = "lower the rate"

    def __init__(self, model: torch.nn.Linear, bad: tuple[int, ...] = ()) -> None:
        self.model, self.bad = model, bad
        self.clip_groups = {"all": list(model.parameters())}
        self.losses: list[float] = []
        self.weights: list[torch.Tensor] = []  # after each step

    def lr_factor(self, step: int) -> float:
        return 1.0

    def batch(self, step: int) -> tuple[torch.Tensor, torch.Tensor]:
        x = torch.linspace(-1, 1, 8)[:, None] + 0.01 * step
        return x, 2 * x + 1

    def backward(self, batch: tuple[torch.Tensor, torch.Tensor], step: int) -> dict[str, Any]:
        x, y = batch
        loss = ((self.model(x) - y) ** 2).mean()
        (loss * (float("nan") if step in self.bad else 1.0)).backward()
        return {"loss": loss.item()}

    def after_step(self, step: int, logs: dict[str, Any], norms: dict[str, float]) -> None:
        self.losses.append(logs["loss"])
        self.weights.append(torch.cat([p.detach().flatten() for p in self.model.parameters()]))


def _run(out: Path, total: int) -> tuple[Run, torch.nn.Linear]:
    torch.manual_seed(0)
    model = torch.nn.Linear(1, 1)
    opt = torch.optim.SGD(model.parameters(), lr=0.1)
    return Run(out, model, opt, smoke_config(), {}, total, "line", progress=False), model


def test_fit_trains_and_skips_a_step_with_nan_gradients(tmp_path: Path) -> None:
    run, model = _run(tmp_path, 40)
    stage = Line(model, bad=(5,))
    assert fit(run, stage)
    assert run.step == 40 and stage.losses[-1] < stage.losses[0] / 100
    assert torch.equal(stage.weights[5], stage.weights[4])  # step 6 applied nothing
    assert not torch.equal(stage.weights[6], stage.weights[5])
    assert run.skipped == 1
    run.checkpoint()
    run.close(curve=False)
    assert [e["skipped_step"] for e in read_log(tmp_path / "log.jsonl")
            if "skipped_step" in e] == [6]
    assert _run(tmp_path, 40)[0].skipped == 1  # kept in state.pt


def test_fit_gives_up_after_too_many_bad_steps_in_a_row(tmp_path: Path) -> None:
    run, model = _run(tmp_path, 40)
    with pytest.raises(TrainingError, match=r"2 steps in a row \(to step 5\).*lower the rate"):
        fit(run, Line(model, bad=(1, 3, 4)))  # one alone is skipped, two in a row stop it
    assert run.skipped == 3


def test_fit_stops_at_max_steps_and_resumes_where_it_stopped(tmp_path: Path) -> None:
    run, model = _run(tmp_path / "stopped", 12)
    assert not fit(run, Line(model), max_steps=5)
    assert run.step == 5
    run.checkpoint()
    run, model = _run(tmp_path / "stopped", 12)
    assert run.step == 5 and fit(run, Line(model))
    run.checkpoint()
    straight, model = _run(tmp_path / "straight", 12)
    assert fit(straight, Line(model))
    straight.checkpoint()
    a, b = (read_weights(tmp_path / d / "model.safetensors") for d in ("stopped", "straight"))
    assert all(torch.equal(a[k], b[k]) for k in a)


def test_pretraining_stops_at_a_nan_gradient_and_keeps_its_last_checkpoint(
        smoke_store: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """Pretraining has no step that may overflow: the first NaN loss stops it with one line,
    and the weights on disk are the last good checkpoint's (none of NaN)."""
    from interactron import pretrain as stage

    real = stage.build_criterion

    def broken_after_three(*args: Any) -> Any:
        criterion, calls = real(*args), []

        def loss(out: Any, targets: Any) -> Any:
            calls.append(1)
            total, parts = criterion(out, targets)
            return (total * float("nan") if len(calls) > 3 else total), parts
        return loss

    monkeypatch.setattr(stage, "build_criterion", broken_after_three)
    cfg = smoke_config("pretrain.iterations=8", "pretrain.checkpoint_every=2",
                       "pretrain.eval_every=1000")
    with pytest.raises(TrainingError, match=r"1 step in a row \(to step 4\).*pretrain\.lr"):
        stage.pretrain(cfg, smoke_store, tmp_path / "run", progress=False)
    assert read_meta(tmp_path / "run")["step"] == 2
    weights = read_weights(tmp_path / "run" / "model.safetensors")
    assert all(v.isfinite().all() for v in weights.values())


class Logged(Line):
    """:class:`Line` that logs each step's loss, as the stages do."""

    def __init__(self, model: torch.nn.Linear, run: Run) -> None:
        super().__init__(model)
        self.run = run

    def after_step(self, step: int, logs: dict[str, Any], norms: dict[str, float]) -> None:
        super().after_step(step, logs, norms)
        self.run.record({"step": step, "loss": logs["loss"]})


def test_a_resumed_run_logs_each_step_once(tmp_path: Path) -> None:
    """Killed between checkpoints (at 5, steps 6-9 logged, no checkpoint since): the resumed
    run drops the entries past its checkpoint, and logs them once as it redoes them."""
    run, model = _run(tmp_path, 12)
    assert not fit(run, Logged(model, run), max_steps=5)
    run.checkpoint()
    assert not fit(run, Logged(model, run), max_steps=9)
    run.close(curve=False)  # as kill -9 leaves it: steps to 9 logged, state.pt at 5
    run, model = _run(tmp_path, 12)
    assert run.step == 5 and fit(run, Logged(model, run))
    run.close(curve=False)
    steps = [e["step"] for e in read_log(tmp_path / "log.jsonl")]
    assert steps == list(range(1, 13)), steps
