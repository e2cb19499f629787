"""Hooks of θ's outer update (Algorithm 1, line 14): the frame its loss is on, and how its
gradient is taken through the inner step."""

from __future__ import annotations

import numpy as np
import torch
from torch import Tensor

Params = dict[str, Tensor]


class FirstFrame:
    """The frame of the trajectory whose detection loss updates θ: f₀ (the paper)."""

    def __call__(self, rng: np.random.Generator, frames: int) -> int:
        return 0


class RandomFrame(FirstFrame):
    """``options.theta_frame: random``: a frame drawn from the trajectory (the authors' code)."""

    def __call__(self, rng: np.random.Generator, frames: int) -> int:
        return int(rng.integers(0, frames))


class SecondOrderTheta:
    """∇θ L_det(θᵢ, ·) through the inner step, second order (the paper)."""

    def __call__(self, loss: Tensor, theta: Params, theta_i: Params) -> list[Tensor]:
        return list(torch.autograd.grad(loss, list(theta.values()), retain_graph=True))


class FirstOrderTheta(SecondOrderTheta):
    """``options.theta_first_order``: Σᵢ ∂L_det/∂θᵢ, without the term through the inner step
    (the authors' code; φ's gradient stays second order, or the learned loss would get none)."""

    def __call__(self, loss: Tensor, theta: Params, theta_i: Params) -> list[Tensor]:
        grads = torch.autograd.grad(loss, list(theta_i.values()), retain_graph=True)
        return [g.sum(0) for g in grads]
