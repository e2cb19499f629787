"""Pseudo-label adaptation of the multi-frame model (paper appendix): at test time, one SGD step
on θ towards the model's own frame-0 detections, weighted by their confidence, then detect
again. Labels are matched to the queries that produced them (no Hungarian matching needed), so
only the class term has a gradient: confident queries are pushed to their class, the rest
towards background, each in proportion to its confidence."""

from __future__ import annotations

from typing import Any

import torch
import torch.nn.functional as F
from torch import Tensor

from interactron.frames import TaskFrames
from interactron.methods.base import Params, loss_step
from interactron.methods.multi_frame import MultiFrame


class PseudoLabel(MultiFrame):
    """Multi-frame, then one SGD step of θ towards its own confident frame-0 detections."""

    name = "multi-frame-pseudo-label"
    does = "fused, adapted to its own pseudo-labels"
    adapts = True

    def task_logits(self, theta: Params, memory: Tensor, ref: Tensor | None) -> Tensor:
        """Multi-frame's fused frame-0 class logits (Q, C) of one task."""
        one = TaskFrames(memory[None], None if ref is None else ref[None], [])
        return self.predict_with(theta, one, per_task=False)["logits"][0]

    def pseudo_loss(self, theta: Params, memory: Tensor, ref: Tensor | None) -> Tensor:
        logits = self.task_logits(theta, memory, ref)
        prob = logits.detach().sigmoid()
        conf, label = prob.max(-1)
        keep = conf >= self.cfg.pseudo_label.threshold
        classes = torch.arange(logits.shape[-1], device=logits.device)
        target = ((classes == label[:, None]) & keep[:, None]).to(logits.dtype)
        per_query = F.binary_cross_entropy_with_logits(logits, target, reduction="none").sum(-1)
        return (conf * per_query).sum() / conf.sum().clamp_min(1e-6)

    def predict(self, frames: TaskFrames) -> dict[str, Any]:
        adapted = loss_step(self.pseudo_loss, self.theta(), frames, self.cfg.pseudo_label.lr)
        return self.predict_with(adapted, frames, per_task=True)
