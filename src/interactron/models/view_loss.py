"""The view teacher's hand-made loss of one task's logits: frame 0's confident detections and
the classes the other views vouch for become frame 0's pseudo-labels. Pure tensors, so the
view-teacher method and the view-prior option both read it from here."""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import Tensor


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


def view_loss(logits: Tensor, threshold: float, floor: float, background: float) -> Tensor:
    """The confidence-weighted class loss of frame 0 towards :func:`view_targets` of one task's
    logits (F, Q, C), each query weighing at least ``background``; a gradient reaches frame
    0's logits only."""
    target, weight = view_targets(logits, threshold, floor)
    per_query = F.binary_cross_entropy_with_logits(logits[0], target, reduction="none")
    return (per_query.sum(-1) * weight.clamp_min(background)).sum()
