"""What both training stages (``pretrain``, ``train``) share around their step: a run directory
that resumes from ``state.pt``, the run log, the progress bar, the clock, checkpoints and the
learning curve. Each stage writes its own loop over steps with a :class:`Run` beside it, so the
training step reads top to bottom in the stage's file (nanoGPT-style).
"""

from __future__ import annotations

import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import torch
from tqdm import tqdm

from interactron.checkpoint import CheckpointError, article, load_weights, save_checkpoint
from interactron.config import Config
from interactron.runlog import RunLog
from interactron.viz import plot_training_curve


class Run:
    """One training run in ``out``: resumed from ``state.pt`` where one exists (weights,
    optimiser, step, time and whatever else the stage saved, in :attr:`state`).

    ``writes``: whether this process writes the run (under torchrun, rank 0 only); ``kind``,
    if given, is saved with the state and a run of another kind is refused on resume;
    ``upgrade`` makes a state of an older layout fit the model.
    """

    def __init__(self, out: Path, model: torch.nn.Module, opt: torch.optim.Optimizer,
                 cfg: Config, meta: dict[str, Any], total: int, desc: str,
                 progress: bool = True, writes: bool = True, kind: str | None = None,
                 device: torch.device | None = None,
                 upgrade: Callable[[dict[str, Any]], dict[str, Any]] = lambda state: state
                 ) -> None:
        self.out, self.model, self.opt, self.cfg, self.meta = out, model, opt, cfg, meta
        self.writes, self.kind = writes, kind
        self.step, elapsed = 0, 0.0
        self.state: dict[str, Any] = {}
        path = out / "state.pt"
        if path.is_file():  # resume from the one self-consistent file
            self.state = torch.load(path, weights_only=False, map_location=device)
            if kind is not None and self.state.get("method") != kind:
                raise CheckpointError(f"{out} holds {article(self.state.get('method'))} run, "
                                      f"not {kind}; choose another --out")
            self.state = upgrade(self.state)
            load_weights(model, self.state["model"], str(path))
            opt.load_state_dict(self.state["optimizer"])
            self.step, elapsed = self.state["step"], self.state["elapsed_s"]
        if writes:
            out.mkdir(parents=True, exist_ok=True)
        self.log = RunLog(out) if writes else None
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
                         "elapsed_s": now, **(state or {})})

    def close(self, curve: bool = True) -> None:
        """End the progress bar and the log; draw the learning curve (``curve.png``)."""
        self.bar.close()
        if self.log is not None:
            self.log.close()
            if curve:
                plot_training_curve(self.out / "log.jsonl", self.out / "curve.png")


def set_lr(opt: torch.optim.Optimizer, base_lrs: list[float], factor: float) -> None:
    """Every parameter group at its base rate times ``factor`` (the schedule's value)."""
    for group, base in zip(opt.param_groups, base_lrs, strict=True):
        group["lr"] = base * factor

