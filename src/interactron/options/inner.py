"""Hooks of the inner step (Algorithm 1, line 12): the loss it descends and the step itself."""

from __future__ import annotations

from typing import Any

import torch
from torch import Tensor

from interactron.models.view_loss import view_loss
from interactron.options.hook import Hook

Params = dict[str, Tensor]


def sgd_step(params: Params, grads: Params, lr: float) -> Params:
    """θ − lr · g for every tensor of ``grads``: every SGD step on the detector is this one."""
    return {k: params[k] - lr * g for k, g in grads.items()}


class LearnedLoss(Hook):
    """L_ada^φ(θ, Fᵢ) per task (B,): the supervisor's learned loss over the tasks' pooled
    images and θ's detections ``out`` (B, F, ...) of every frame (the paper)."""

    def __call__(self, supervisor: Any, images: Tensor, out: dict[str, Tensor]) -> Tensor:
        return supervisor.learned_loss(images, out["embed"], out["logits"], out["boxes"])


class ViewPrior(LearnedLoss):
    """``options.view_prior`` = w: the learned loss plus w × the view teacher's hand-made loss
    (:func:`~interactron.models.view_loss.view_loss` of each task's logits (F, Q, C), with the
    view teacher's ``threshold``, ``floor`` and ``background``), in meta-training and at test."""

    def __init__(self, weight: float, threshold: float, floor: float, background: float
                 ) -> None:
        self.weight, self.threshold, self.floor = weight, threshold, floor
        self.background = background

    def __call__(self, supervisor: Any, images: Tensor, out: dict[str, Tensor]) -> Tensor:
        prior = torch.stack([view_loss(x, self.threshold, self.floor, self.background)
                             for x in out["logits"]])
        return super().__call__(supervisor, images, out) + self.weight * prior


class Step(Hook):
    """θᵢ = θ − α gᵢ (the paper)."""

    def __call__(self, theta: Params, grads: Params, alpha: float) -> Params:
        return sgd_step(theta, grads, alpha)


class ElementClip(Step):
    """``options.inner_clip`` = c: each element of α gᵢ clipped to ±c (the authors' code)."""

    def __init__(self, clip: float) -> None:
        self.clip = clip

    def __call__(self, theta: Params, grads: Params, alpha: float) -> Params:
        return {k: theta[k] - (alpha * g).clamp(-self.clip, self.clip) for k, g in grads.items()}
