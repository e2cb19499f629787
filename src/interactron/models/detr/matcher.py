"""Hungarian matching of predictions to ground truth (scipy's linear_sum_assignment)."""

from __future__ import annotations

import torch
from scipy.optimize import linear_sum_assignment
from torch import Tensor

from interactron.models.detr.box_ops import cxcywh_to_xyxy, generalized_iou


class HungarianMatcher:
    """One-to-one assignment minimising class + L1 + GIoU costs, per image.

    ``focal`` selects the sigmoid-focal class cost (Deformable DETR) instead of -softmax prob.
    """

    def __init__(self, cost_class: float, cost_bbox: float, cost_giou: float, focal: bool,
                 alpha: float = 0.25, gamma: float = 2.0) -> None:
        self.cost_class, self.cost_bbox, self.cost_giou = cost_class, cost_bbox, cost_giou
        self.focal, self.alpha, self.gamma = focal, alpha, gamma

    @torch.no_grad()
    def __call__(self, logits: Tensor, boxes: Tensor, targets: list[dict[str, Tensor]]
                 ) -> list[tuple[Tensor, Tensor]]:
        """``logits`` (B, Q, C), ``boxes`` (B, Q, 4) cxcywh -> (pred_idx, tgt_idx) per image."""
        out = []
        for b, tgt in enumerate(targets):
            labels, tboxes = tgt["labels"], tgt["boxes"]
            if len(labels) == 0:
                empty = torch.zeros(0, dtype=torch.int64, device=logits.device)
                out.append((empty, empty))
                continue
            if self.focal:
                p = logits[b].sigmoid()
                neg = (1 - self.alpha) * p**self.gamma * -(1 - p + 1e-8).log()
                pos = self.alpha * (1 - p) ** self.gamma * -(p + 1e-8).log()
                c_class = pos[:, labels] - neg[:, labels]
            else:
                c_class = -logits[b].softmax(-1)[:, labels]
            c_bbox = torch.cdist(boxes[b], tboxes, p=1)
            c_giou = -generalized_iou(cxcywh_to_xyxy(boxes[b]), cxcywh_to_xyxy(tboxes))
            cost = self.cost_class * c_class + self.cost_bbox * c_bbox + self.cost_giou * c_giou
            # non-finite predictions still get matched (their loss, and gradient, stay NaN
            # so that the trainer can skip the step) instead of crashing scipy
            cost = torch.nan_to_num(cost.detach(), nan=1e8, posinf=1e8, neginf=-1e8)
            rows, cols = linear_sum_assignment(cost.cpu().numpy())
            out.append((torch.as_tensor(rows, dtype=torch.int64, device=logits.device),
                        torch.as_tensor(cols, dtype=torch.int64, device=logits.device)))
        return out
