"""Hooks of the outer updates (Algorithm 1, lines 14-16): the frame θ's loss is on, how θ's
gradient is taken through the inner step, how the batch's losses are reduced over its tasks,
and which losses reach which of the supervisor's parameters."""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np
import torch
from torch import Tensor

from interactron.models.detr.criterion import Total
from interactron.models.supervisor import HEADS
from interactron.options.hook import Hook

Params = dict[str, Tensor]


class FirstFrame(Hook):
    """The frame of the trajectory whose detection loss updates θ: f₀ (the paper)."""

    def __call__(self, rng: np.random.Generator, frames: int) -> int:
        return 0


class RandomFrame(FirstFrame):
    """``options.theta_frame: random``: a frame drawn from the trajectory (the authors' code)."""

    def __call__(self, rng: np.random.Generator, frames: int) -> int:
        return int(rng.integers(0, frames))


class SecondOrderTheta(Hook):
    """∇θ L_det(θᵢ, ·) through the inner step, second order (the paper)."""

    def __call__(self, loss: Tensor, theta: Params, theta_i: Params) -> list[Tensor]:
        return list(torch.autograd.grad(loss, list(theta.values()), retain_graph=True))


class FirstOrderTheta(SecondOrderTheta):
    """``options.theta_first_order``: Σᵢ ∂L_det/∂θᵢ, without the term through the inner step
    (the authors' code; φ's gradient stays second order, or the learned loss would get none)."""

    def __call__(self, loss: Tensor, theta: Params, theta_i: Params) -> list[Tensor]:
        grads = torch.autograd.grad(loss, list(theta_i.values()), retain_graph=True)
        return [g.sum(0) for g in grads]


LossFn = Callable[..., Tensor]  # L_det(outputs, targets[, total]): a method's detection loss


class BatchMean(Hook):
    """An outer loss (θ's on its frame, φ's on every frame) over the whole batch at once,
    divided by the batch's box count as DETR normalises a batch: a mean in which each task
    weighs by its boxes (the CPU and local presets, which were trained so)."""

    def __call__(self, loss: LossFn, out: dict[str, Any], targets: list[dict[str, Tensor]],
                 per_task: int, total: Total) -> Tensor:
        """``loss`` of flat outputs ``out`` (B·``per_task`` rows, task-major) and ``targets``;
        ``total`` turns this slice's counts into the batch's (see :class:`Reduction`)."""
        return loss(out, targets, total)


class TaskSum(BatchMean):
    """``options.outer_loss: task_sum``: Σᵢ L_det(θᵢ, ·), each task's DETR loss over its own
    boxes, summed over the tasks: Algorithm 1's Σᵢ (lines 14-15) and the authors' code (one
    backward a task, gradients accumulated)."""

    def __call__(self, loss: LossFn, out: dict[str, Any], targets: list[dict[str, Tensor]],
                 per_task: int, total: Total) -> Tensor:
        tasks = range(len(targets) // per_task)
        return sum((loss(rows(out, i * per_task, (i + 1) * per_task),
                         targets[i * per_task:(i + 1) * per_task]) for i in tasks),
                   out["logits"].new_zeros(()))


def rows(out: dict[str, Any], start: int, stop: int) -> dict[str, Any]:
    """Rows ``start:stop`` of (N, ...) outputs, auxiliary layers included."""
    res: dict[str, Any] = {k: out[k][start:stop] for k in ("logits", "boxes", "embed")}
    if "aux" in out:
        res["aux"] = [rows(a, start, stop) for a in out["aux"]]
    return res


class SplitSupervisor(Hook):
    """φ and ρ stepped by their own lines of Algorithm 1: the policy's parameters (its tokens
    and head, ρ) get ∇ρ L_pol alone (line 16), the rest of the supervisor (the shared trunk and
    the loss head, φ) ∇φ L_det(θᵢ, Fᵢ) alone (line 15): imitation does not train the learned
    loss's trunk (the paper)."""

    def __call__(self, loss_phi: Tensor, loss_pol: Tensor,
                 named: list[tuple[str, Tensor]]) -> list[Tensor | None]:
        """The gradient of every supervisor parameter in ``named`` (None: none reaches it)."""
        grads: dict[str, Tensor | None] = {}
        for loss, own in ((loss_phi, False), (loss_pol, True)):
            part = [(n, p) for n, p in named if is_policy(n) == own]
            grads.update(zip([n for n, _ in part], _grad(loss, [p for _, p in part]),
                             strict=True))
        return [grads[n] for n, _ in named]


class SharedTrunk(SplitSupervisor):
    """``options.policy_trains_trunk``: one gradient of L_det + L_pol over the whole
    supervisor, so the trunk that the learned loss reads also learns to imitate P_exp (the
    authors' code: one backward of their sum; the CPU and local presets, trained so)."""

    def __call__(self, loss_phi: Tensor, loss_pol: Tensor,
                 named: list[tuple[str, Tensor]]) -> list[Tensor | None]:
        return _grad(loss_phi + loss_pol, [p for _, p in named])


def is_policy(name: str) -> bool:
    """Whether a supervisor parameter is the policy's own (ρ: its tokens and head)."""
    return name.startswith(HEADS["policy"])


def _grad(loss: Tensor, params: list[Tensor]) -> list[Tensor | None]:
    if not params or not loss.requires_grad:
        return [None] * len(params)
    return list(torch.autograd.grad(loss, params, allow_unused=True))
