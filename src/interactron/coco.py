"""COCO scoring (faster-coco-eval): detections as COCO result records, and their AP, AP50,
AP75, APs, APm, APl and per-class AP against a store's ground truth.

COCO's size thresholds (32² and 96² pixels) are meant for ~640 px images; they are rescaled by
``image_size / 640`` so that small / medium / large keep their meaning at 128 or 300 px. An AP
of -1 (COCO's convention) means the ground truth holds no object of that size.
"""

from __future__ import annotations

import contextlib
import io
from pathlib import Path
from typing import Any

import numpy as np
import torch
from faster_coco_eval import COCO, COCOeval_faster

COCO_REFERENCE_SIZE = 640
METRICS = ("AP", "AP50", "AP75", "APs", "APm", "APl")
MINUS_ONE = "-1: the test tasks hold no object of that size (COCO's convention)"


def area_ranges(image_size: int) -> list[list[float]]:
    """[all, small, medium, large] area ranges in pixels² for ``image_size`` images."""
    s = image_size / COCO_REFERENCE_SIZE
    small, medium = (32 * s) ** 2, (96 * s) ** 2
    return [[0.0, 1e10], [0.0, small], [small, medium], [medium, 1e10]]


class ScoreError(ValueError):
    """Detections whose scores or boxes are no finite numbers (a detector that diverged)."""


def _check_finite(detections: list[dict[str, torch.Tensor]]) -> None:
    """Refuse, in one line naming the value and what to lower, detections that are NaN or
    infinite: COCO would stop on them with its own error."""
    bad = [d for d in detections
           if not (torch.isfinite(d["scores"]).all() and torch.isfinite(d["boxes"]).all())]
    if bad:
        values = torch.cat([bad[0]["scores"].flatten(), bad[0]["boxes"].flatten()])
        value = values[~torch.isfinite(values)][0].item()
        raise ScoreError(f"detection scores are {value} (not finite) on {len(bad)} of "
                         f"{len(detections)} image(s): the detector diverged; lower the step "
                         "that adapts it (adapt.alpha, or a baseline's tent.lr, "
                         "pseudo_label.lr or view_teacher.lr) or the learning rates it was "
                         "trained with")


def to_coco_results(detections: list[dict[str, torch.Tensor]], image_ids: list[int]
                    ) -> list[dict[str, Any]]:
    """Detections (xyxy pixel boxes, scores, 0-based labels) as COCO result records; a
    non-finite score or box raises :class:`ScoreError`."""
    _check_finite(detections)
    out = []
    for det, image_id in zip(detections, image_ids, strict=True):
        for box, score, label in zip(det["boxes"].tolist(), det["scores"].tolist(),
                                     det["labels"].tolist(), strict=True):
            x0, y0, x1, y1 = box
            out.append({"image_id": int(image_id), "category_id": int(label) + 1,
                        "bbox": [x0, y0, x1 - x0, y1 - y0], "score": float(score)})
    return out


def coco_metrics(gt_path: str | Path, results: list[dict[str, Any]], image_size: int,
                 image_ids: list[int] | None = None) -> dict[str, Any]:
    """AP, AP50, AP75, APs, APm, APl and per-class AP (NaN where a class has no ground truth);
    ``image_ids``: score only these images (default: all of the ground truth)."""
    with contextlib.redirect_stdout(io.StringIO()):
        gt = COCO(str(gt_path))
        names = {c["id"]: c["name"] for c in gt.loadCats(gt.getCatIds())}
        if not results:
            return {**dict.fromkeys(METRICS, 0.0), "per_class": {}}
        dt = gt.loadRes(results)
        ev = COCOeval_faster(gt, dt, "bbox")
        ev.params.areaRng = area_ranges(image_size)
        if image_ids is not None:
            ev.params.imgIds = list(image_ids)
        ev.evaluate()
        ev.accumulate()
        ev.summarize()
    stats = {k: float(v) for k, v in zip(METRICS, ev.stats[:6], strict=True)}
    precision = np.asarray(ev.eval["precision"])  # (iou, recall, class, area, maxdets)
    per_class = {}
    for k, cat_id in enumerate(ev.params.catIds):
        p = precision[:, :, k, 0, -1]
        per_class[names[cat_id]] = float(p[p > -1].mean()) if (p > -1).any() else float("nan")
    return {**stats, "per_class": per_class}
