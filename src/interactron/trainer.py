"""The training loop both stages (``pretrain``, ``train``) run, nanoGPT-style: :func:`fit`
takes a batch, lets the stage fill the gradients, sums them over processes, clips, steps and
hands the step to the stage's hooks (log, evaluation, checkpoints). Around it, a :class:`Run`:
the run directory that resumes from ``state.pt``, the run log, the progress bar, the clock,
checkpoints and the learning curve. The processes' collectives come in as :class:`Processes`
(``train`` passes torchrun's), so this layer knows no process group.
"""

from __future__ import annotations

import contextlib
import math
import sys
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Protocol

import torch
from tqdm import tqdm

from interactron.checkpoint import (
    CheckpointError,
    article,
    is_finished,
    load_weights,
    read_config,
    read_meta,
    read_state,
    save_checkpoint,
)
from interactron.config import WHERE_AND_HOW_OFTEN, Config, first_difference
from interactron.integrity import DamagedFile, read_json
from interactron.locks import exclusive
from interactron.runlog import RunLog
from interactron.viz import plot_training_curve

CONTINUE = "--continue"  # how a user says: go on with a run under a changed config


def owned(out: Path, writes: bool = True) -> contextlib.AbstractContextManager[None]:
    """The run directory's lock, held while a process trains into it (where it ``writes``:
    under torchrun, rank 0 alone)."""
    return exclusive(out, "run directory") if writes else contextlib.nullcontext()


def config_change(saved: dict[str, Any], cfg: Config) -> str | None:
    """How ``cfg`` differs from a run's ``saved`` config, where a result depends on it."""
    return first_difference(saved, cfg.to_dict(), names=("the run", "the config"),
                            ignore=WHERE_AND_HOW_OFTEN)


def refuse_change(out: Path, diff: str | None, finished: bool, proceed: bool) -> str | None:
    """``diff`` when a run may go on under the changed config (``proceed``, unfinished);
    otherwise a :class:`CheckpointError` saying what to do. None: nothing changed."""
    if diff is None:
        return None
    if finished:
        raise CheckpointError(f"{out} holds a finished run of another config ({diff}); train "
                              f"into another --out ({CONTINUE} goes on with unfinished runs "
                              "only)")
    if not proceed:
        raise CheckpointError(f"{out} holds a run of another config ({diff}); rerun it with its "
                              f"own config, train into another --out, or pass {CONTINUE} to go "
                              "on with this config")
    return diff


def check_run(out: Path, cfg: Config, kind: str, proceed: bool = False
              ) -> tuple[dict[str, Any] | None, dict[str, Any] | None]:
    """What ``out`` holds before a stage trains ``kind`` (a method, or 'detector') into it:
    (its meta, its final test metrics if it is finished), both None for a new run. A run of
    another kind, or of another config (unless ``proceed``, and unfinished), is refused."""
    if not (out / "meta.json").is_file():
        return None, None  # nothing yet, or only state.pt: the Run checks its config
    try:
        meta = read_meta(out)
        saved = read_config(out, meta)
    except CheckpointError:
        if not (out / "state.pt").is_file():
            raise
        return None, None  # the Run checks the state's config; its checkpoint rewrites both
    held = meta.get("method", "detector")
    if held != kind:
        raise CheckpointError(f"{out} holds {article(held)} run, not {kind}; choose another "
                              "--out")
    finished = is_finished(out, meta)
    refuse_change(out, config_change(saved.to_dict(), cfg), finished, proceed)
    if finished and (out / "test_metrics.json").is_file():
        try:
            return meta, read_json(out / "test_metrics.json", "delete it and rerun the same "
                                   "command: the run's final evaluation is made again")
        except DamagedFile as exc:
            raise CheckpointError(str(exc)) from None
    return meta, None


class TrainingError(RuntimeError):
    """Training cannot go on (e.g. the gradients keep coming out NaN)."""


class Run:
    """One training run of ``total`` steps in ``out``: resumed from ``state.pt`` where one
    exists (weights, optimiser, step, time, skipped steps and whatever else the stage saved,
    in :attr:`state`).

    ``writes``: whether this process writes the run (under torchrun, rank 0 only); ``kind``,
    if given, is saved with the state and a run of another kind is refused on resume, as is a
    state of another config unless ``proceed`` (the change is then logged). The optimiser's
    learning rates as built are the schedule's base rates (:attr:`base_lrs`).
    """

    def __init__(self, out: Path, model: torch.nn.Module, opt: torch.optim.Optimizer,
                 cfg: Config, meta: dict[str, Any], total: int, desc: str,
                 progress: bool = True, writes: bool = True, kind: str | None = None,
                 device: torch.device | None = None, proceed: bool = False) -> None:
        self.out, self.model, self.opt, self.cfg, self.meta = out, model, opt, cfg, meta
        self.total, self.writes, self.kind = total, writes, kind
        self.base_lrs = [g["lr"] for g in opt.param_groups]  # before a resumed state's
        self.step, elapsed = 0, 0.0
        self.state: dict[str, Any] = {}
        changed = None
        path = out / "state.pt"
        if path.is_file():  # resume from the one self-consistent file
            self.state = read_state(path, device)
            if kind is not None and self.state.get("method") != kind:
                raise CheckpointError(f"{out} holds {article(self.state.get('method'))} run, "
                                      f"not {kind}; choose another --out")
            changed = refuse_change(out, config_change(self.state.pop("config"), cfg), False,
                                    proceed)  # read_state refuses a state without its config
            load_weights(model, self.state["model"], str(path))
            opt.load_state_dict(self.state["optimizer"])
            self.step, elapsed = self.state["step"], self.state["elapsed_s"]
        self.skipped = self.state.get("skipped", 0)  # steps with NaN / inf gradients
        if writes:
            out.mkdir(parents=True, exist_ok=True)
        self.log = RunLog(out, self.step) if writes else None
        if changed is not None:
            self.record({"step": self.step, "continued_with_another_config": changed})
        self.bar = tqdm(total=total, initial=self.step, desc=desc,
                        disable=not (progress and writes), dynamic_ncols=True)
        self.start = time.perf_counter() - elapsed

    def seconds(self) -> float:
        """Training time so far, over every resumed part of the run."""
        return time.perf_counter() - self.start

    def minutes(self) -> float:
        """Training time so far, in minutes (what the log records)."""
        return self.seconds() / 60

    def out_of_time(self, max_minutes: float | None) -> bool:
        """Whether the run has trained ``max_minutes`` (never, for None)."""
        return max_minutes is not None and self.seconds() > 60 * max_minutes

    def advance(self) -> int:
        """Count a finished step; returns the number of steps done."""
        self.step += 1
        self.bar.update(1)
        return self.step

    def record(self, entry: dict[str, Any]) -> None:
        """One log entry (with ``step``), where this process writes the run."""
        if self.log is not None:
            self.log.record(entry)

    def checkpoint(self, meta: dict[str, Any] | None = None,
                   state: dict[str, Any] | None = None) -> None:
        """Weights, config and meta (with the step and time), then ``state.pt`` to resume
        from; ``meta`` and ``state`` add the stage's own entries."""
        if not self.writes:
            return
        now = self.seconds()
        kind = {} if self.kind is None else {"method": self.kind}
        save_checkpoint(self.out, self.model, self.cfg,
                        {**self.meta, "step": self.step, "elapsed_s": now, **(meta or {})},
                        {**kind, "model": self.model.state_dict(),
                         "optimizer": self.opt.state_dict(), "step": self.step,
                         "elapsed_s": now, "skipped": self.skipped, **(state or {})})

    def close(self, curve: bool = True) -> None:
        """End the progress bar and the log; draw the learning curve (``curve.png``)."""
        self.bar.close()
        if self.log is not None:
            self.log.close()
            if curve:
                try:
                    plot_training_curve(self.out / "log.jsonl", self.out / "curve.png")
                except DamagedFile as exc:  # the run is whole; only its picture is not drawn
                    print(f"warning: no curve.png: {exc}", file=sys.stderr)


def set_lr(opt: torch.optim.Optimizer, base_lrs: list[float], factor: float) -> None:
    """Every parameter group at its base rate times ``factor`` (the schedule's value)."""
    for group, base in zip(opt.param_groups, base_lrs, strict=True):
        group["lr"] = base * factor


def _alone_sum(params: Sequence[torch.nn.Parameter]) -> None:
    """One process's gradients are the batch's already."""


@dataclass(frozen=True)
class Processes:
    """How the processes of a run agree in :func:`fit`: their gradients summed, and whether
    any of them asks to stop. The default is one process alone."""

    sum_gradients: Callable[[Sequence[torch.nn.Parameter]], None] = _alone_sum
    any_rank: Callable[[bool], bool] = bool


ALONE = Processes()


class Stage(Protocol):
    """What a training stage gives :func:`fit`: its batches, how it fills the gradients, its
    schedule and clip, and what follows each step (log, evaluation, checkpoints)."""

    grad_clip: float  # the gradient-norm clip of each group of clip_groups
    clip_groups: dict[str, list[torch.nn.Parameter]]  # by name: the parameters clipped together
    max_bad_steps: int  # steps with NaN / inf gradients in a row (each skipped) before giving up
    remedy: str  # what the error of too many such steps tells the user to do

    def lr_factor(self, step: int) -> float:
        """The schedule: step ``step``'s factor on the base learning rates."""

    def batch(self, step: int) -> Any:
        """Step ``step``'s batch (this process's share of it), a function of (seed, step)."""

    def backward(self, batch: Any, step: int) -> dict[str, Any]:
        """Fill this process's gradients for ``batch``; returns what to log of the step."""

    def after_step(self, step: int, logs: dict[str, Any], norms: dict[str, float]) -> None:
        """After ``step`` steps: the step's ``logs`` and clipped groups' gradient ``norms``."""


def fit(run: Run, stage: Stage, processes: Processes = ALONE, max_minutes: float | None = None,
        max_steps: int | None = None) -> bool:
    """Train ``run`` to its last step: batch, backward, gradients summed over ``processes``,
    clipped per group, applied, then the stage's hooks. A step with a NaN / inf gradient is
    skipped (and logged); ``stage.max_bad_steps`` of them in a row raise :class:`TrainingError`.
    Returns False where ``max_minutes`` of training or ``max_steps`` stopped it first (every
    process at the same step)."""
    opt = run.opt
    params = [p for g in opt.param_groups for p in g["params"]]
    in_row = 0
    try:  # the bar ends its line before any error message
        while run.step < run.total:
            step = run.step
            if processes.any_rank(run.out_of_time(max_minutes) or
                                  (max_steps is not None and step >= max_steps)):
                return False
            batch = stage.batch(step)
            set_lr(opt, run.base_lrs, stage.lr_factor(step))
            opt.zero_grad(set_to_none=True)
            logs = stage.backward(batch, step)
            processes.sum_gradients(params)  # each process's share: the batch's gradient
            norms = {name: float(torch.nn.utils.clip_grad_norm_(group, stage.grad_clip))
                     for name, group in stage.clip_groups.items()}
            if all(math.isfinite(v) for v in norms.values()):
                opt.step()
                in_row = 0
            else:
                run.skipped, in_row = run.skipped + 1, in_row + 1
                run.record({"step": step + 1, "skipped_step": step + 1,
                            **{f"grad_norm_{k}": v for k, v in norms.items()}})
                if in_row >= stage.max_bad_steps:
                    raise TrainingError(
                        f"{in_row} step{'s' if in_row > 1 else ''} in a row (to step "
                        f"{step + 1}) had NaN/inf gradients, none applied; {stage.remedy} (a "
                        f"rerun resumes from the last checkpoint in {run.out})")
            stage.after_step(run.advance(), logs, norms)
    finally:
        run.bar.close()
    return True
