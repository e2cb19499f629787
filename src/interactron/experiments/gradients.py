"""Gradients of frame 0 that only the experiments read: parts of the detection loss, the
label-free direction that raises every score, and how two gradients compare.

Every function takes the method (an :class:`~interactron.methods.interactron.Interactron`
or any method with ``theta``, ``decode`` and a criterion) as an argument; gradients carry a
leading task dimension B, one θ copy a task.
"""

from __future__ import annotations

import itertools
from collections.abc import Callable, Iterator
from typing import Any

import torch
from torch import Tensor

from interactron.data.features import FeatureCache
from interactron.data.tree import follow
from interactron.frames import TaskFrames
from interactron.methods.base import Method, Params, first_frame, frame, task_slice

PARTS = ("class_matched", "class_unmatched", "boxes")  # SetCriterion.weighted_terms's: L_det


def top_scores(out: dict[str, Any]) -> Tensor:
    """The sum of every query's top class score (sigmoid, as the focal head scores) over the
    decoder layers of one frame's outputs (auxiliary layers included)."""
    return sum(o["logits"].sigmoid().amax(-1).sum() for o in [out, *out.get("aux", [])])


def frame0_gradients(method: Method, frames: TaskFrames, loss_of: Callable[[dict], Tensor],
                     params: Params | None = None) -> Params:
    """∇θ of ``loss_of(frame 0's outputs)`` at ``params`` (per task; default: the method's θ
    copied per task), also under an evaluator's no_grad."""
    if params is None:
        params = {k: v.expand(len(frames.memory), *v.shape) for k, v in method.theta().items()}
    with torch.enable_grad():
        theta = {k: v.detach().clone().requires_grad_() for k, v in params.items()}
        out = frame(method.decode(theta, first_frame(frames), per_task=True), 0)
        grads = torch.autograd.grad(loss_of(out), list(theta.values()), allow_unused=True)
    return {k: torch.zeros_like(v) if g is None else g
            for (k, v), g in zip(theta.items(), grads, strict=True)}


def detection_gradients(method: Method, frames: TaskFrames, part: str = "all",
                        params: Params | None = None) -> Params:
    """∇θ L_det(θ, [f₀]) of every task, each against its own boxes (at ``params``, per task;
    default: the method's θ); ``part`` (one of :data:`PARTS`, the keys of
    :meth:`SetCriterion.weighted_terms`): of that part of L_det alone."""
    def loss(out: dict) -> Tensor:
        return sum(method.detection_loss(task_slice(out, i), [f[0]]) if part == "all" else
                   method.criterion.weighted_terms(task_slice(out, i), [f[0]])[part]
                   for i, f in enumerate(frames.targets))
    return frame0_gradients(method, frames, loss, params)


def score_shift_gradients(method: Method, frames: TaskFrames) -> Params:
    """∇θ of minus the sum of every frame-0 query's top class score over the decoder layers,
    per task: a direction that reads no label, along which a step raises every score."""
    return frame0_gradients(method, frames, lambda out: -top_scores(out))


def project_out(a: Params, d: Params) -> Params:
    """aᵢ without its component along dᵢ, per task; differentiable in a."""
    dot = sum((a[k] * d[k]).flatten(1).sum(1) for k in d)
    c = dot / sum(d[k].pow(2).flatten(1).sum(1) for k in d).clamp_min(1e-24)
    return {k: a[k] - c.view(-1, *[1] * (d[k].dim() - 1)) * d[k] for k in d}


def gradient_cosine(a: Params, b: Params) -> Tensor:
    """cos(aᵢ, bᵢ) per task (B,) of two gradients over the θ tensors of ``b``."""
    dot = sum((a[k] * b[k]).flatten(1).sum(1) for k in b)
    na = sum(a[k].pow(2).flatten(1).sum(1) for k in b)
    nb = sum(b[k].pow(2).flatten(1).sum(1) for k in b)
    return dot / (na * nb).clamp_min(1e-24).sqrt()


def every_trajectory(method: Any, cache: FeatureCache, task: int, chunk: int = 64
                     ) -> Iterator[tuple[list[list[int]], TaskFrames, Params, Tensor]]:
    """Every one of ``task``'s 4ⁿ trajectories of the cached tree, ``chunk`` at a time in
    base-A order, for a learned-loss ``method``: (actions, frames, ∇θ L_ada, IFGA) of each
    chunk, frame 0's gradient computed once (it is the same for all; it reads the labels)."""
    theta = {k: v.detach() for k, v in method.theta().items()}
    every = [list(a) for a in itertools.product(range(method.n_actions), repeat=cache.depth)]
    tree = cache.tree(task)
    g_det = method.detection_gradients(cache.gather([task], [[0]]))
    for start in range(0, len(every), chunk):
        acts = every[start:start + chunk]
        frames = cache.gather([task] * len(acts), [follow(tree, a) for a in acts])
        g_ada = method.inner_gradients(theta, frames, create_graph=False)
        yield acts, frames, g_ada, method.ifga(frames, g_ada, g_det)
