"""The DETR set loss: Hungarian matching, then class (focal or CE) + L1 + GIoU per layer."""

from __future__ import annotations

from collections.abc import Callable

import torch
import torch.nn.functional as F
from torch import Tensor

from interactron.config import DetectorConfig
from interactron.models.detr.box_ops import cxcywh_to_xyxy, generalized_iou
from interactron.models.detr.matcher import HungarianMatcher


def sigmoid_focal_loss(logits: Tensor, target: Tensor, alpha: float, gamma: float,
                       reduce: bool = True) -> Tensor:
    """Focal loss (Lin et al. 2017) of independent per-class sigmoids: summed, or per element
    where ``reduce`` is false."""
    p = logits.sigmoid()
    ce = F.binary_cross_entropy_with_logits(logits, target, reduction="none")
    p_t = p * target + (1 - p) * (1 - target)
    loss = ce * (1 - p_t) ** gamma
    loss = (alpha * target + (1 - alpha) * (1 - target)) * loss
    return loss.sum() if reduce else loss


Total = Callable[[float], float]  # a count of this batch -> the count its losses divide by


def _own(count: float) -> float:
    return count


class SetCriterion:
    """Loss of a detector's output dict against targets [{labels (N,), boxes (N, 4) cxcywh}].

    The output holds ``logits`` and ``boxes`` of the last decoder layer, optionally ``aux``
    (earlier layers) and ``enc`` (dense predictions on encoder tokens); each is matched and
    scored on its own, and the weighted terms are summed. Every term is a sum divided by a
    count of the batch (boxes, or class weights); ``total`` maps that count to the one to
    divide by, so that a slice of a batch split over processes gives its share of the loss.
    """

    def __init__(self, num_classes: int, matcher: HungarianMatcher, w_class: float,
                 w_bbox: float, w_giou: float, focal: bool, eos_coef: float = 0.1,
                 alpha: float = 0.25, gamma: float = 2.0) -> None:
        self.num_classes, self.matcher = num_classes, matcher
        self.w_class, self.w_bbox, self.w_giou = w_class, w_bbox, w_giou
        self.focal, self.eos_coef, self.alpha, self.gamma = focal, eos_coef, alpha, gamma

    def single(self, logits: Tensor, boxes: Tensor, targets: list[dict[str, Tensor]],
               num_boxes: float, total: Total = _own) -> dict[str, Tensor]:
        """Class, L1 and GIoU terms for one set of predictions; the class term also split into
        its matched queries' share and the others' (``class_matched`` + ``class_unmatched``)."""
        indices = self.matcher(logits, boxes, targets)
        batch = torch.cat([torch.full_like(p, b) for b, (p, _) in enumerate(indices)])
        pred = torch.cat([p for p, _ in indices])
        tgt_labels = torch.cat([t["labels"][j] for t, (_, j) in zip(targets, indices,
                                                                     strict=True)])
        tgt_boxes = torch.cat([t["boxes"][j] for t, (_, j) in zip(targets, indices,
                                                                   strict=True)])
        if self.focal:
            onehot = torch.zeros_like(logits)
            onehot[batch, pred, tgt_labels] = 1.0
            per_query = sigmoid_focal_loss(logits, onehot, self.alpha, self.gamma,
                                           reduce=False).sum(-1) / num_boxes
        else:
            classes = torch.full(logits.shape[:2], self.num_classes, dtype=torch.int64,
                                 device=logits.device)
            classes[batch, pred] = tgt_labels
            weight = torch.ones(self.num_classes + 1, dtype=logits.dtype, device=logits.device)
            weight[-1] = self.eos_coef
            # the weighted mean of cross-entropy, as a sum over the (global) weight sum
            per_query = F.cross_entropy(logits.transpose(1, 2), classes, weight,
                                        reduction="none") / total(float(weight[classes].sum()))
        matched = torch.zeros(logits.shape[:2], dtype=torch.bool, device=logits.device)
        matched[batch, pred] = True
        src = boxes[batch, pred]
        loss_bbox = (src - tgt_boxes).abs().sum() / num_boxes
        giou = torch.diag(generalized_iou(cxcywh_to_xyxy(src), cxcywh_to_xyxy(tgt_boxes)))
        loss_giou = (1 - giou).sum() / num_boxes
        return {"class": per_query.sum(), "bbox": loss_bbox, "giou": loss_giou,
                "class_matched": per_query[matched].sum(),
                "class_unmatched": per_query[~matched].sum()}

    def weighted_terms(self, out: dict, targets: list[dict[str, Tensor]], total: Total = _own
                       ) -> dict[str, Tensor]:
        """The weighted loss of every decoder layer (and the encoder's proposals) split in
        three parts that add up to it: ``class_matched`` (the class term of the queries matched
        to a box), ``class_unmatched`` (of the others, pushed to background) and ``boxes``."""
        num_boxes = max(total(float(sum(len(t["labels"]) for t in targets))), 1.0)
        sets = [out, *out.get("aux", [])] + ([out["enc"]] if "enc" in out else [])
        parts = dict.fromkeys(("class_matched", "class_unmatched", "boxes"),
                              out["logits"].new_zeros(()))
        for o in sets:
            t = self.single(o["logits"], o["boxes"], targets, num_boxes, total)
            parts["class_matched"] = parts["class_matched"] + self.w_class * t["class_matched"]
            parts["class_unmatched"] = (parts["class_unmatched"]
                                        + self.w_class * t["class_unmatched"])
            parts["boxes"] = parts["boxes"] + self.w_bbox * t["bbox"] + self.w_giou * t["giou"]
        return parts

    def __call__(self, out: dict, targets: list[dict[str, Tensor]], total: Total = _own
                 ) -> tuple[Tensor, dict]:
        """Total weighted loss and its unweighted parts (for logging)."""
        num_boxes = max(total(float(sum(len(t["labels"]) for t in targets))), 1.0)
        sets = [("", out)] + [(f"aux{i}_", a) for i, a in enumerate(out.get("aux", []))]
        if "enc" in out:
            sets.append(("enc_", out["enc"]))
        loss = out["logits"].new_zeros(())
        parts: dict[str, Tensor] = {}
        for prefix, o in sets:
            terms = self.single(o["logits"], o["boxes"], targets, num_boxes, total)
            loss = loss + (self.w_class * terms["class"] + self.w_bbox * terms["bbox"]
                           + self.w_giou * terms["giou"])
            parts.update({prefix + k: terms[k].detach() for k in ("class", "bbox", "giou")})
        return loss, parts


def build_criterion(cfg: DetectorConfig, num_classes: int) -> SetCriterion:
    """The set loss over the detector's classes: the data's, or ``cfg.num_classes`` where the
    head is wider (the paper's 1235 LVIS classes over fewer AI2-THOR categories)."""
    num_classes = max(num_classes, cfg.num_classes)
    matcher = HungarianMatcher(cfg.cost_class, cfg.cost_bbox, cfg.cost_giou, cfg.focal)
    return SetCriterion(num_classes, matcher, cfg.cost_class, cfg.cost_bbox, cfg.cost_giou,
                        cfg.focal, cfg.eos_coef)
