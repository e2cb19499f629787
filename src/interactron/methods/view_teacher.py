"""View teacher: a hand-made test-time loss that learns by moving (a peer the paper lacks).

The frozen detector's confident detections in the *other* views of a random trajectory vouch
for the classes present around the agent. Each such class is mapped back to frame 0 by
matching: the frame-0 query that scores it highest, if it scores it at least
``view_floor``, becomes a pseudo-label of that class (its own box), next to frame 0's own
confident detections. One SGD step of θ on the confidence-weighted class loss of these
labels (every other query pushed towards background), then frame 0 is detected again.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import torch
import torch.nn.functional as F
from torch import Tensor

from interactron.config import AdaptConfig
from interactron.frames import TaskFrames
from interactron.methods.base import Method, Params, first_frame, frame, loss_step


def view_targets(logits: Tensor, threshold: float, floor: float) -> tuple[Tensor, Tensor]:
    """(targets (Q, C), weights (Q,)) for frame 0 from one task's logits (F, Q, C): frame 0's
    detections scoring ≥ ``threshold`` and, for each class some later frame detects with
    ≥ ``threshold``, frame 0's best query for it if that scores ≥ ``floor``."""
    prob = logits.detach().sigmoid()
    p0 = prob[0]  # (Q, C)
    conf, label = p0.max(-1)
    classes = torch.arange(p0.shape[-1], device=p0.device)
    target = ((classes == label[:, None]) & (conf >= threshold)[:, None]).to(p0.dtype)
    weight = torch.where(conf >= threshold, conf, torch.zeros_like(conf))
    if prob.shape[0] > 1:
        seen = prob[1:].amax((0, 1))  # (C,) best score of each class in the other views
        best, query = p0.max(0)  # frame 0's best query per class
        vouched = ((seen >= threshold) & (best >= floor)).to(p0.dtype)  # (C,)
        # (Q, C): 1 where query q is class c's best and c is vouched for (vmap-friendly)
        rows = torch.arange(p0.shape[0], device=p0.device)[:, None]
        mark = (query[None] == rows).to(p0.dtype) * vouched[None]
        target = torch.maximum(target, mark)
        weight = torch.maximum(weight, (mark * seen[None]).amax(1))
    return target, weight


def view_loss(logits: Tensor, t: AdaptConfig) -> Tensor:
    """The view teacher's loss of one task's logits (F, Q, C): the confidence-weighted class
    loss of frame 0 towards :func:`view_targets`; a gradient reaches frame 0's logits only."""
    target, weight = view_targets(logits, t.view_threshold, t.view_floor)
    per_query = F.binary_cross_entropy_with_logits(logits[0], target, reduction="none")
    return (per_query.sum(-1) * weight.clamp_min(t.view_background)).sum()


class ViewTeacher(Method):
    name = "view-teacher"
    moves = True  # P_rand, the trajectories Interactron-Rand sees

    def next_action(self, frames: TaskFrames | None, rng: np.random.Generator) -> int:
        return int(rng.integers(0, self.n_actions))

    def view_loss(self, theta: Params, memory: Tensor, ref: Tensor | None) -> Tensor:
        return view_loss(self.decode_task(theta, memory, ref)["logits"], self.cfg.adapt)

    def predict(self, frames: TaskFrames) -> dict[str, Any]:
        adapted = loss_step(self.view_loss, self.theta(), frames, self.cfg.adapt.view_lr)
        return frame(self.decode(adapted, first_frame(frames), per_task=True), 0)
