"""The authors' evaluator's metric, "pooled AP", kept beside COCO's (:mod:`interactron.coco`)
so that this benchmark's numbers can be set next to the paper's. It is not COCO AP.

The rule, re-implemented from a reading of the authors' public evaluator (its numbers are
the paper's tables):

1. Per image, class-agnostic greedy NMS at IoU 0.5 over all its detections.
2. Per class present in the image's ground truth: the IoU matrix between that class's
   detections (highest score first) and its ground-truth boxes, matched by
   :func:`authors_matching`. A detection holding at least one ground truth is a true
   positive whose IoU is its best IoU with any ground truth of its class (not necessarily the
   one it holds); any other detection of the class is a false positive. A ground truth held
   by nobody (or held at IoU 0) is a miss; a class without detections misses all its boxes.
3. Detections of classes absent from the image's ground truth are false positives (IoU 0) if
   the class is one of the benchmark's categories, else dropped.
4. Every outcome keeps its box's area (the detection's; a miss: its ground truth's) as a
   fraction of the frame; only those strictly between 0 and 1 count.
5. At an IoU threshold t, true positives with IoU < t become false positives; misses stay
   what they were (a ground truth whose detection fails t is not counted as missed).
6. One precision / recall curve pooled over every class and image: at each score threshold
   s = 0.00, 0.01, ..., 0.99, detections scoring >= s give precision TP / (TP + FP) and recall
   TP / (TP + misses), both 0 when TP is 0. The misses never grow with s, so a ground truth
   whose detection scores below s is left out of recall's denominator.
7. A sentinel point (precision 0, recall 1e-6 above the lowest threshold's) goes first. For
   each of the 101 recall levels 1.00, 0.99, ..., 0.00: the first point, in order of rising
   s, whose recall is at most the level (else the last point), and the best precision up to
   and including it. AP is the mean of those 101 values (the evaluator's comment says
   11-point interpolation; the code samples 101 levels).
8. pooled AP50 / AP75: AP at t = 0.5 / 0.75; pooled AP (the authors' "mAP"): the mean of AP
   over t = 0.50, 0.55, ..., 0.95.

The detections scored are this project's (the same top-scoring ones COCO gets), not the
authors' softmax argmax with the no-object winners dropped.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

NMS_IOU = 0.5  # the evaluator's class-agnostic NMS
SCORE_STEP = 0.01  # score thresholds 0.00, 0.01, ..., 0.99
RECALL_STEP = 0.01  # recall levels 1.00, 0.99, ..., 0.00
SCORE_THRESHOLDS = np.arange(0.0, 1.0, SCORE_STEP)
RECALL_LEVELS = np.arange(1.0, -RECALL_STEP / 2, -RECALL_STEP)
SENTINEL_RECALL_GAP = 1e-6  # the sentinel point's recall above the lowest threshold's
AP_IOUS = np.arange(0.5, 1.0, 0.05)  # 0.50, 0.55, ..., 0.95: the authors' "mAP"
AP50_IOU, AP75_IOU = 0.5, 0.75
MIN_AREA, MAX_AREA = 0.0, 1.0  # fraction of the frame, both bounds excluded
NO_MATCH = -1
TP, FP, MISS = 0, 1, 2  # outcome kinds
POOLED_METRICS = {"pooled_ap50": "pooled AP50", "pooled_ap75": "pooled AP75",
                  "pooled_ap": "pooled AP"}  # key -> label ("the authors' evaluator")


@dataclass(frozen=True)
class Outcomes:
    """Pooled outcomes: one entry per detection (TP or FP) or missed ground truth (MISS),
    with its IoU, score (0 for a miss) and box area as a fraction of the frame."""

    kind: np.ndarray
    iou: np.ndarray
    score: np.ndarray
    area: np.ndarray

    @staticmethod
    def join(parts: list[Outcomes]) -> Outcomes:
        """The outcomes of several images (or classes) as one set."""
        if not parts:
            return Outcomes(*(np.zeros(0) for _ in range(4)))
        return Outcomes(*(np.concatenate([getattr(p, f) for p in parts])
                          for f in ("kind", "iou", "score", "area")))


def box_iou(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """IoU of every xyxy box of ``a`` with every one of ``b`` (0 where the union is empty)."""
    a, b = a.reshape(-1, 4), b.reshape(-1, 4)
    lo = np.maximum(a[:, None, :2], b[None, :, :2])
    hi = np.minimum(a[:, None, 2:], b[None, :, 2:])
    inter = np.clip(hi - lo, 0, None).prod(-1)
    union = box_area(a)[:, None] + box_area(b)[None, :] - inter
    return np.divide(inter, union, out=np.zeros_like(inter), where=union > 0)


def box_area(boxes: np.ndarray) -> np.ndarray:
    """Area of xyxy boxes."""
    return (boxes[:, 2] - boxes[:, 0]) * (boxes[:, 3] - boxes[:, 1])


def nms(boxes: np.ndarray, scores: np.ndarray, iou: float = NMS_IOU) -> np.ndarray:
    """Greedy NMS: indices kept, highest score first; a box overlapping a kept one by more
    than ``iou`` is dropped."""
    order = np.argsort(-scores, kind="stable")
    overlaps = box_iou(boxes[order], boxes[order])
    keep: list[int] = []
    dropped = np.zeros(len(order), dtype=bool)
    for k in range(len(order)):
        if not dropped[k]:
            keep.append(k)
            dropped |= overlaps[k] > iou
    return order[np.asarray(keep, dtype=np.int64)]


def authors_matching(ious: np.ndarray) -> np.ndarray:
    """The ground truth -> detection assignment of the authors' evaluator (``ious``:
    detections x ground truths, detections highest score first): per ground truth, the
    index of the detection holding it, or NO_MATCH.

    A proposal round, repeated at most once per ground truth: every detection proposes to
    the ground truth at its current place in its own IoU ranking; each ground truth in turn
    takes the proposer of highest IoU (the first on ties) and frees the detection it held;
    a ground truth with no positive-IoU proposer is given detection 0 (a quirk of their code:
    detection 0, the top-scoring one, can thus hold several ground truths); free detections
    then move one place down their ranking. Rounds stop once min(#detections, #ground
    truths) detections are held. A ground truth held at IoU 0 counts as unheld.
    """
    n_det, n_gt = ious.shape
    ranking = np.argsort(-ious, axis=1, kind="stable")
    place = np.zeros(n_det, dtype=np.int64)
    free = np.ones(n_det, dtype=bool)
    holder = np.full(n_gt, NO_MATCH, dtype=np.int64)
    for _ in range(n_gt):
        proposal = ranking[np.arange(n_det), place]
        for g in range(n_gt):
            winner = int(np.argmax(np.where(proposal == g, ious[:, g], 0.0)))
            if holder[g] not in (NO_MATCH, winner):
                free[holder[g]] = True
            holder[g] = winner
            free[winner] = False
        place[free] += 1
        if np.count_nonzero(~free) >= min(n_det, n_gt):
            break
    held = holder != NO_MATCH
    held[held] = ious[holder[held], np.flatnonzero(held)] > 0
    return np.where(held, holder, NO_MATCH)


def class_outcomes(boxes: np.ndarray, scores: np.ndarray, gt_boxes: np.ndarray,
                   frame_area: float) -> Outcomes:
    """Outcomes of one class in one image: its detections (highest score first) against its
    ground truth."""
    gt_area = box_area(gt_boxes) / frame_area
    if len(boxes) == 0:
        return Outcomes(np.full(len(gt_boxes), MISS), np.zeros(len(gt_boxes)),
                        np.zeros(len(gt_boxes)), gt_area)
    ious = box_iou(boxes, gt_boxes)
    holder = authors_matching(ious)
    holds = np.isin(np.arange(len(boxes)), holder)
    missed = holder == NO_MATCH
    n_miss = int(missed.sum())
    return Outcomes(np.concatenate([np.where(holds, TP, FP), np.full(n_miss, MISS)]),
                    np.concatenate([ious.max(1), np.zeros(n_miss)]),
                    np.concatenate([scores, np.zeros(n_miss)]),
                    np.concatenate([box_area(boxes) / frame_area, gt_area[missed]]))


def image_outcomes(boxes: np.ndarray, scores: np.ndarray, labels: np.ndarray,
                   gt_boxes: np.ndarray, gt_labels: np.ndarray, categories: set[int],
                   frame_area: float) -> Outcomes:
    """Outcomes of one image (xyxy boxes, any unit; ``frame_area`` in the same unit²):
    NMS, then each ground-truth class matched, then the other classes' detections as false
    positives where they are among ``categories`` (dropped otherwise)."""
    kept = nms(boxes, scores)
    boxes, scores, labels = boxes[kept], scores[kept], labels[kept]
    parts = [class_outcomes(boxes[labels == c], scores[labels == c], gt_boxes[gt_labels == c],
                            frame_area) for c in np.unique(gt_labels)]
    stray = np.isin(labels, list(categories)) & ~np.isin(labels, gt_labels)
    parts.append(Outcomes(np.full(int(stray.sum()), FP), np.zeros(int(stray.sum())),
                          scores[stray], box_area(boxes[stray]) / frame_area))
    return Outcomes.join(parts)


def curve(outcomes: Outcomes, iou: float) -> tuple[np.ndarray, np.ndarray]:
    """Precision and recall at each of SCORE_THRESHOLDS, true positives under ``iou`` counted
    as false positives, misses fixed."""
    inside = (outcomes.area > MIN_AREA) & (outcomes.area < MAX_AREA)
    kind, score = outcomes.kind[inside], outcomes.score[inside]
    hit = (kind == TP) & (outcomes.iou[inside] >= iou)
    wrong = (kind == FP) | ((kind == TP) & ~hit)
    misses = np.count_nonzero(kind == MISS)
    above = score[None, :] >= SCORE_THRESHOLDS[:, None]
    tp = (above & hit).sum(1).astype(float)
    fp = (above & wrong).sum(1).astype(float)
    some = tp > 0
    precision = np.divide(tp, tp + fp, out=np.zeros_like(tp), where=some)
    recall = np.divide(tp, tp + misses, out=np.zeros_like(tp), where=some)
    return precision, recall


def interpolated_ap(precision: np.ndarray, recall: np.ndarray) -> float:
    """The mean over RECALL_LEVELS of the evaluator's interpolated precision (rule 7 of the
    module docstring); ``recall`` is non-increasing, as :func:`curve` gives it."""
    p = np.concatenate([[0.0], precision])
    r = np.concatenate([[recall[0] + SENTINEL_RECALL_GAP], recall])
    at_most = r[None, :] <= RECALL_LEVELS[:, None]
    first = np.where(at_most.any(1), at_most.argmax(1), len(r) - 1)
    return float(np.maximum.accumulate(p)[first].mean())


def pooled_ap(outcomes: Outcomes, ious: np.ndarray | list[float]) -> float:
    """The evaluator's AP, averaged over the IoU thresholds ``ious``."""
    return float(np.mean([interpolated_ap(*curve(outcomes, t)) for t in ious]))


def outcomes_of(gt: dict[str, Any], results: list[dict[str, Any]], image_size: int,
                image_ids: list[int] | None = None) -> Outcomes:
    """Pooled outcomes of COCO result records against COCO ground truth ``gt`` (its images,
    or only ``image_ids``)."""
    ids = [im["id"] for im in gt["images"]] if image_ids is None else list(image_ids)
    truth = {i: ([], []) for i in ids}
    for a in gt["annotations"]:
        if a["image_id"] in truth:
            truth[a["image_id"]][0].append(a["bbox"])
            truth[a["image_id"]][1].append(a["category_id"])
    found = {i: ([], [], []) for i in ids}
    for r in results:
        if r["image_id"] in found:
            for part, value in zip(found[r["image_id"]], (r["bbox"], r["score"],
                                                          r["category_id"]), strict=True):
                part.append(value)
    categories = {c["id"] for c in gt["categories"]}
    return Outcomes.join([
        image_outcomes(xyxy(found[i][0]), np.asarray(found[i][1], dtype=float),
                       np.asarray(found[i][2], dtype=np.int64), xyxy(truth[i][0]),
                       np.asarray(truth[i][1], dtype=np.int64), categories,
                       float(image_size) ** 2) for i in ids])


def xyxy(xywh: list[list[float]]) -> np.ndarray:
    """COCO [x, y, w, h] boxes as an (n, 4) xyxy array."""
    b = np.asarray(xywh, dtype=float).reshape(-1, 4)
    return np.concatenate([b[:, :2], b[:, :2] + b[:, 2:]], axis=1)


def pooled_metrics(gt: str | Path | dict[str, Any], results: list[dict[str, Any]],
                   image_size: int, image_ids: list[int] | None = None) -> dict[str, float]:
    """pooled_ap50, pooled_ap75 and pooled_ap (the authors' "mAP") of COCO result records
    against COCO ground truth (a path or the loaded dict)."""
    truth = gt if isinstance(gt, dict) else json.loads(Path(gt).read_text())
    outcomes = outcomes_of(truth, results, image_size, image_ids)
    return {"pooled_ap50": pooled_ap(outcomes, [AP50_IOU]),
            "pooled_ap75": pooled_ap(outcomes, [AP75_IOU]),
            "pooled_ap": pooled_ap(outcomes, AP_IOUS)}
