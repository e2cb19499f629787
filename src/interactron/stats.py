"""Paired bootstrap of COCO AP over tasks: is one method's gain over another more than noise?

COCO's AP is a corpus-level number (precision/recall pooled over images), so a per-task
difference cannot simply be averaged. :class:`Matches` runs COCO's greedy matching once per
(image, category) and keeps, for every detection, its score and whether it is a true positive
at each IoU threshold; :meth:`Matches.ap` then recomputes AP for any multiset of images
(weights = how often each image was drawn) exactly as COCO's ``accumulate`` would for the
repeated images. :func:`paired_bootstrap` draws the same task resamples for two methods, so
the interval is of the *difference* on the same tasks.

Only what the evaluator uses is implemented: bounding boxes, area range "all", no crowd
annotations, at most ``max_dets`` detections an image. ``tests/test_stats.py`` checks AP, AP50
and AP75 against faster-coco-eval.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

IOU_THRESHOLDS = np.linspace(0.5, 0.95, 10)
RECALL_THRESHOLDS = np.linspace(0.0, 1.0, 101)
METRIC_IOUS = {"AP": slice(None), "AP50": slice(0, 1), "AP75": slice(5, 6)}


def box_iou(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """IoU matrix of xywh boxes (N, 4) × (M, 4), as COCO computes it for bounding boxes."""
    ax1, ay1 = a[:, 0] + a[:, 2], a[:, 1] + a[:, 3]
    bx1, by1 = b[:, 0] + b[:, 2], b[:, 1] + b[:, 3]
    w = np.minimum(ax1[:, None], bx1[None]) - np.maximum(a[:, None, 0], b[None, :, 0])
    h = np.minimum(ay1[:, None], by1[None]) - np.maximum(a[:, None, 1], b[None, :, 1])
    inter = np.clip(w, 0, None) * np.clip(h, 0, None)
    union = (a[:, 2] * a[:, 3])[:, None] + (b[:, 2] * b[:, 3])[None] - inter
    return np.where(union > 0, inter / np.where(union > 0, union, 1), 0.0)


def greedy_match(dt_boxes: np.ndarray, gt_boxes: np.ndarray) -> np.ndarray:
    """(T, N) bool: whether each detection (sorted by score, best first) is matched at each
    IoU threshold, by COCO's rule: each detection takes the unmatched ground truth it
    overlaps most, if that IoU reaches the threshold."""
    tp = np.zeros((len(IOU_THRESHOLDS), len(dt_boxes)), dtype=bool)
    if not len(dt_boxes) or not len(gt_boxes):
        return tp
    ious = box_iou(dt_boxes, gt_boxes)
    for t, thr in enumerate(IOU_THRESHOLDS):
        taken = np.zeros(len(gt_boxes), dtype=bool)
        for d in range(len(dt_boxes)):
            best, m = min(thr, 1 - 1e-10), -1
            for g in range(len(gt_boxes)):
                if not taken[g] and ious[d, g] >= best:
                    best, m = ious[d, g], g
            if m >= 0:
                taken[m], tp[t, d] = True, True
    return tp


@dataclass
class _Category:
    image: np.ndarray  # (N,) image index of each detection, in COCO's pooled score order
    tp: np.ndarray  # (T, N) bool
    gt_per_image: np.ndarray  # (I,) ground-truth count of this category in each image


class Matches:
    """Every detection of a method on a set of images, matched to the ground truth once."""

    def __init__(self, gt: dict[str, Any], results: list[dict[str, Any]],
                 image_ids: list[int] | None = None, max_dets: int = 100) -> None:
        """``gt``: a COCO ground-truth dict; ``results``: COCO result records (xywh boxes);
        ``image_ids``: the images to score (default: every image of ``gt``)."""
        ids = sorted(image_ids if image_ids is not None else (im["id"] for im in gt["images"]))
        self.image_ids = ids
        index = {i: k for k, i in enumerate(ids)}
        cats = sorted(c["id"] for c in gt["categories"])
        gts: dict[tuple[int, int], list[list[float]]] = {}
        for a in gt["annotations"]:
            if a["image_id"] in index:
                gts.setdefault((a["image_id"], a["category_id"]), []).append(a["bbox"])
        dts: dict[tuple[int, int], list[tuple[float, list[float]]]] = {}
        for r in results:
            if r["image_id"] in index:
                dts.setdefault((r["image_id"], r["category_id"]), []).append(
                    (r["score"], r["bbox"]))
        self.categories: list[_Category] = []
        for c in cats:
            gt_count = np.array([len(gts.get((i, c), ())) for i in ids], dtype=np.float64)
            images, scores, tps = [], [], []
            for i in ids:
                det = sorted(dts.get((i, c), ()), key=lambda d: -d[0])[:max_dets]
                if not det:
                    continue
                boxes = np.array([d[1] for d in det], dtype=np.float64).reshape(-1, 4)
                truth = np.array(gts.get((i, c), []), dtype=np.float64).reshape(-1, 4)
                tps.append(greedy_match(boxes, truth))
                scores.append(np.array([d[0] for d in det]))
                images.append(np.full(len(det), index[i]))
            if images:
                score = np.concatenate(scores)
                order = np.argsort(-score, kind="mergesort")  # COCO's pooled order
                image = np.concatenate(images)[order]
                tp = np.concatenate(tps, axis=1)[:, order]
            else:
                image, tp = np.zeros(0, dtype=np.int64), np.zeros((len(IOU_THRESHOLDS), 0), bool)
            self.categories.append(_Category(image, tp, gt_count))

    def ap(self, weights: np.ndarray | None = None) -> dict[str, np.ndarray]:
        """AP, AP50 and AP75 for image weights (R, I) (R resamples; None: every image once),
        each of shape (R,); a category without ground truth in a resample is left out, as
        COCO leaves it out."""
        w = np.ones((1, len(self.image_ids))) if weights is None else np.atleast_2d(weights)
        per_cat, valid = [], []
        for cat in self.categories:
            n_gt = w @ cat.gt_per_image  # (R,)
            dw = w[:, cat.image][:, None, :]  # (R, 1, N) weight of each detection
            tp = np.cumsum(dw * cat.tp[None], axis=2)  # (R, T, N)
            fp = np.cumsum(dw * ~cat.tp[None], axis=2)
            recall = tp / np.maximum(n_gt, 1e-12)[:, None, None]
            precision = tp / np.maximum(tp + fp, np.finfo(np.float64).eps)
            envelope = np.maximum.accumulate(precision[..., ::-1], axis=2)[..., ::-1]
            # each recall threshold takes the precision of the first detection reaching it
            reached = np.searchsorted(RECALL_THRESHOLDS, recall, side="right")
            covered = np.diff(reached, axis=2, prepend=0)
            ap = (envelope * covered).sum(2) / len(RECALL_THRESHOLDS)  # (R, T)
            per_cat.append(ap)
            valid.append(n_gt > 0)
        aps, ok = np.stack(per_cat), np.stack(valid)  # (C, R, T), (C, R)
        count = np.maximum(ok.sum(0), 1)
        return {name: ((aps[..., s].mean(-1)) * ok).sum(0) / count
                for name, s in METRIC_IOUS.items()}


def resample_weights(n_images: int, n_resamples: int, seed: int) -> np.ndarray:
    """(R, I) counts of each image in R bootstrap resamples of I images."""
    rng = np.random.default_rng([seed, 4242])
    draws = rng.integers(0, n_images, size=(n_resamples, n_images))
    return np.stack([np.bincount(d, minlength=n_images) for d in draws]).astype(np.float64)


def paired_bootstrap(a: Matches | list[Matches], b: Matches | list[Matches],
                     n_resamples: int = 1000, seed: int = 0, chunk: int = 100
                     ) -> dict[str, dict[str, float]]:
    """Per metric: the gain of ``a`` over ``b`` on all tasks, and its 95 % percentile interval
    over paired task resamples (both scored on the same resampled tasks). Either may be
    several runs (seeds) of one method: its AP is then their mean."""
    runs_a = a if isinstance(a, list) else [a]
    runs_b = b if isinstance(b, list) else [b]
    ids = runs_b[0].image_ids
    if any(r.image_ids != ids for r in [*runs_a, *runs_b]):
        raise ValueError("paired bootstrap needs both methods scored on the same tasks")
    w = resample_weights(len(ids), n_resamples, seed)

    def resampled(r: Matches, start: int | None) -> dict[str, np.ndarray]:
        """``r``'s APs on the resamples from ``start`` (None: on every task once), kept on
        ``r``: a baseline compared with many rows is resampled once."""
        memo = r.__dict__.setdefault("_resampled", {})
        key = (len(ids), n_resamples, seed, chunk, start)
        if key not in memo:
            memo[key] = r.ap(None if start is None else w[start:start + chunk])
        return memo[key]

    def mean_ap(runs: list[Matches], start: int | None) -> dict[str, np.ndarray]:
        aps = [resampled(r, start) for r in runs]
        return {k: np.mean([p[k] for p in aps], axis=0) for k in METRIC_IOUS}

    full_a, full_b = mean_ap(runs_a, None), mean_ap(runs_b, None)
    diffs: dict[str, list[np.ndarray]] = {k: [] for k in METRIC_IOUS}
    for start in range(0, n_resamples, chunk):
        pa, pb = mean_ap(runs_a, start), mean_ap(runs_b, start)
        for k in METRIC_IOUS:
            diffs[k].append(pa[k] - pb[k])
    out = {}
    for k in METRIC_IOUS:
        d = np.concatenate(diffs[k])
        lo, hi = np.percentile(d, [2.5, 97.5])
        out[k] = {"gain": float(full_a[k][0] - full_b[k][0]), "lo": float(lo), "hi": float(hi)}
    return out


def points(x: float) -> str:
    """``+1.2`` / ``-0.3`` points to one decimal; a value that rounds to zero is ``0.0``, never
    ``-0.0`` (a sign that the figure does not carry)."""
    text = f"{x:+.1f}"
    return "0.0" if text in ("+0.0", "-0.0") else text


def interval_text(r: dict[str, float], scale: float = 100.0) -> str:
    """'+1.2 [+0.3, +2.0]': a gain and its interval, in points."""
    return (f"{points(scale * r['gain'])} [{points(scale * r['lo'])}, "
            f"{points(scale * r['hi'])}]")
