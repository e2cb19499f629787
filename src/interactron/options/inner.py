"""Hooks of the inner step (Algorithm 1, line 12): the loss it descends and the step itself."""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import torch
from torch import Tensor

Params = dict[str, Tensor]


def sgd_step(params: Params, grads: Params, lr: float) -> Params:
    """θ − lr · g for every tensor of ``grads``: every SGD step on the detector is this one."""
    return {k: params[k] - lr * g for k, g in grads.items()}


class LearnedLoss:
    """L_ada^φ(θ, Fᵢ) per task (B,): the supervisor's learned loss over the tasks' pooled
    images and θ's detections ``out`` (B, F, ...) of every frame (the paper)."""

    def __call__(self, supervisor: Any, images: Tensor, out: dict[str, Tensor]) -> Tensor:
        return supervisor.learned_loss(images, out["embed"], out["logits"], out["boxes"])


class ViewPrior(LearnedLoss):
    """``options.view_prior`` = w: the learned loss plus w × the view teacher's hand-made loss
    (``view_loss`` of one task's logits (F, Q, C)), in meta-training and at test."""

    def __init__(self, weight: float, view_loss: Callable[[Tensor], Tensor]) -> None:
        self.weight, self.view_loss = weight, view_loss

    def __call__(self, supervisor: Any, images: Tensor, out: dict[str, Tensor]) -> Tensor:
        prior = torch.stack([self.view_loss(x) for x in out["logits"]])
        return super().__call__(supervisor, images, out) + self.weight * prior


class Step:
    """θᵢ = θ − α gᵢ (the paper)."""

    def __call__(self, theta: Params, grads: Params, alpha: float) -> Params:
        return sgd_step(theta, grads, alpha)


class ElementClip(Step):
    """``options.inner_clip`` = c: each element of α gᵢ clipped to ±c (the authors' code)."""

    def __init__(self, clip: float) -> None:
        self.clip = clip

    def __call__(self, theta: Params, grads: Params, alpha: float) -> Params:
        return {k: theta[k] - (alpha * g).clamp(-self.clip, self.clip) for k, g in grads.items()}
