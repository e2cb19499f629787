"""The authors' pooled metric (interactron.pooled_metric) on hand-made cases, each value worked
out by hand in its comments, and in `interactron evaluate` / `interactron report` beside COCO's.

Frames are 10 x 10 px, so a 4 x 4 box covers 0.16 of the frame (areas stay inside (0, 1)).
Scores sit between the 0.01 threshold grid's points (0.955 passes thresholds 0.00..0.95).
The curve has 100 score thresholds; AP is the mean over 101 recall levels 1.00..0.00 of the
best precision up to the first curve point (after a precision-0 sentinel placed 1e-6 above
the lowest threshold's recall) whose recall is at most the level.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from typer.testing import CliRunner

from interactron.cli import app
from interactron.coco import coco_metrics
from interactron.pooled_metric import authors_matching, pooled_metrics
from interactron.report import markdown_table, summarise

SIZE = 10  # px
CATEGORIES = ("mug", "book")  # category ids 1 and 2
A = [0, 0, 4, 4]  # xywh boxes
B = [5, 5, 4, 4]
C = [1, 1, 4, 4]


def truth(*images: list[tuple[list[float], int]]) -> dict[str, Any]:
    """COCO ground truth: per image (1, 2, ...), its (xywh box, category id) pairs."""
    anns = [{"id": k, "image_id": i, "category_id": c, "bbox": b, "area": b[2] * b[3],
             "iscrowd": 0}
            for k, (i, (b, c)) in enumerate(((i, a) for i, im in enumerate(images, 1)
                                             for a in im), 1)]
    return {"images": [{"id": i, "width": SIZE, "height": SIZE, "file_name": f"{i}.png"}
                       for i in range(1, len(images) + 1)],
            "annotations": anns,
            "categories": [{"id": i, "name": n} for i, n in enumerate(CATEGORIES, 1)]}


def det(image: int, box: list[float], category: int, score: float) -> dict[str, Any]:
    """A COCO result record."""
    return {"image_id": image, "category_id": category, "bbox": box, "score": score}


def test_two_images_three_truths_four_detections() -> None:
    # image 1: mug A, book B; image 2: mug C.
    # d1 mug = A (0.955) TP; d2 book = B (0.355) TP; d3 mug = C (0.655) TP;
    # d4 book in image 2 (0.855), which holds no book: a known class, so a FP. No misses.
    gt = truth([(A, 1), (B, 2)], [(C, 1)])
    results = [det(1, A, 1, 0.955), det(1, B, 2, 0.355), det(2, C, 1, 0.655),
               det(2, [6, 6, 3, 3], 2, 0.855)]
    # thresholds 0.00-0.35: 3 TP 1 FP, p = 0.75; 0.36-0.65: p = 2/3; 0.66-0.85: p = 0.5;
    # 0.86-0.95: p = 1; 0.96-0.99: nothing. Recall is 3/3, 2/2, 1/1, 1/1: with no misses it
    # stays 1 (the denominator is TP + misses, so it shrinks with the TP).
    # level 1.00: first point with r <= 1 is threshold 0.00 -> max(0, 0.75) = 0.75;
    # levels 0.99..0.00: first point with r <= level is one of the empty ones, after every
    # point -> best precision 1. AP50 = (0.75 + 100) / 101.
    m = pooled_metrics(gt, results, SIZE)
    assert m["pooled_ap50"] == pytest.approx(100.75 / 101)
    # every IoU is 1, so every threshold gives the same curve
    assert m["pooled_ap75"] == pytest.approx(100.75 / 101)
    assert m["pooled_ap"] == pytest.approx(100.75 / 101)


def test_pooling_over_classes_differs_from_coco_per_class_mean(tmp_path: Path) -> None:
    # the same case: COCO scores each class alone: mugs AP 1 (two TPs first); books: the FP
    # (0.855) ranks above the TP (0.355), precision 1/2 at recall 1, AP 0.5; mean 0.75.
    # Pooled, the book FP sits among the mug TPs: 0.9975.
    gt = truth([(A, 1), (B, 2)], [(C, 1)])
    results = [det(1, A, 1, 0.955), det(1, B, 2, 0.355), det(2, C, 1, 0.655),
               det(2, [6, 6, 3, 3], 2, 0.855)]
    path = tmp_path / "gt.json"
    path.write_text(json.dumps(gt))
    coco = coco_metrics(path, results, SIZE)
    assert coco["AP50"] == pytest.approx(0.75, abs=1e-6)
    assert pooled_metrics(path, results, SIZE)["pooled_ap50"] == pytest.approx(100.75 / 101)


def test_an_unmatched_truth_is_a_miss() -> None:
    # image 1: mugs A and B; one detection = A (0.955). B overlaps nothing: a miss.
    # thresholds 0.00-0.95: TP 1, FP 0, misses 1 -> p = 1, r = 1/2; 0.96-0.99: nothing.
    # sentinel recall 0.5 + 1e-6. Levels 1.00..0.51 (50): the sentinel is the first point
    # with r <= level -> 0; levels 0.50..0.00 (51): 1. AP50 = 51 / 101 (COCO's too).
    gt = truth([(A, 1), (B, 1)])
    m = pooled_metrics(gt, [det(1, A, 1, 0.955)], SIZE)
    assert m["pooled_ap50"] == pytest.approx(51 / 101)


def test_a_truth_whose_detection_fails_the_iou_threshold_is_no_miss() -> None:
    # mugs A and B; d1 = A (0.955, IoU 1); d2 = the top half of B, [5, 5, 4, 2] (0.855,
    # IoU 8/16 = 0.5). At IoU 0.75 d2 turns into a FP but B stays matched, not a miss:
    # thresholds 0.00-0.85: TP 1 FP 1, p = 0.5, r = 1/(1 + 0) = 1; 0.86-0.95: p = 1, r = 1.
    # AP75 = (0.5 + 100 * 1) / 101. (COCO's AP75 counts B as missed: 51/101.)
    # At IoU 0.5 both are TPs: p = 1 everywhere up to the empty thresholds -> AP50 = 1.
    gt = truth([(A, 1), (B, 1)])
    m = pooled_metrics(gt, [det(1, A, 1, 0.955), det(1, [5, 5, 4, 2], 1, 0.855)], SIZE)
    assert m["pooled_ap75"] == pytest.approx(100.5 / 101)
    assert m["pooled_ap50"] == pytest.approx(1.0)


def test_no_detections_score_zero() -> None:
    # only misses: TP is 0 at every threshold, so precision and recall are 0 -> AP 0
    assert pooled_metrics(truth([(A, 1)], [(B, 2)]), [], SIZE) == {
        "pooled_ap50": 0.0, "pooled_ap75": 0.0, "pooled_ap": 0.0}
    # nothing at all (no truth, no detections): 0 too
    assert pooled_metrics(truth([]), [], SIZE)["pooled_ap50"] == 0.0


def test_a_duplicate_nms_removes_costs_nothing() -> None:
    # mug A; d1 = A (0.855); d2 = [0, 0, 4, 2.9] (0.955), IoU with d1 and A 11.6/16 = 0.725.
    # class-agnostic NMS at 0.5 keeps d2 (higher score) and drops d1. d2 is a TP with IoU
    # 0.725: AP 1 at IoU 0.50..0.70 (5 thresholds), at 0.75..0.95 (5) a FP with no miss
    # left, TP 0 -> AP 0. pooled_ap = 5/10; AP50 = 1; AP75 = 0.
    m = pooled_metrics(truth([(A, 1)]), [det(1, A, 1, 0.855), det(1, [0, 0, 4, 2.9], 1, 0.955)],
                       SIZE)
    assert m == pytest.approx({"pooled_ap50": 1.0, "pooled_ap75": 0.0, "pooled_ap": 0.5})


def test_a_duplicate_nms_keeps_is_a_false_positive() -> None:
    # mug A; d1 = A (0.855); d2 = [0, 0, 4, 2] (0.955): IoU 0.5 with d1, not above NMS's 0.5,
    # so both stay. Both propose to A, which takes d1 (IoU 1 > 0.5): d2 is a FP ranked first.
    # thresholds 0.00-0.85: TP 1 FP 1, p = 0.5, r = 1; 0.86-0.95: TP 0 -> p = r = 0.
    # level 1.00 -> 0.5; lower levels: best precision up to the first r = 0 point, 0.5.
    # AP50 = 0.5 (COCO's too).
    m = pooled_metrics(truth([(A, 1)]), [det(1, A, 1, 0.855), det(1, [0, 0, 4, 2], 1, 0.955)],
                       SIZE)
    assert m["pooled_ap50"] == pytest.approx(0.5)


def test_classes_outside_the_benchmark_are_dropped() -> None:
    # mug A found (0.955). A stray book (0.995, known class): FP ranked first ->
    # thresholds 0.00-0.95: p = 0.5, r = 1; 0.96-0.99: TP 0 -> 0. AP50 = 0.5.
    # The same stray as category 99 (not one of the benchmark's): dropped -> AP50 = 1.
    gt, hit = truth([(A, 1)]), det(1, A, 1, 0.955)
    assert pooled_metrics(gt, [hit, det(1, B, 2, 0.995)], SIZE)["pooled_ap50"] == \
        pytest.approx(0.5)
    assert pooled_metrics(gt, [hit, det(1, B, 99, 0.995)], SIZE)["pooled_ap50"] == \
        pytest.approx(1.0)


def test_the_top_detection_can_hold_two_truths() -> None:
    # the matching's quirk: a truth with no positive-IoU proposer goes to detection 0.
    # IoU rows: d0 (top score) [0.8, 0.3], d1 [0.6, 0.0]. Round 1: both propose to truth 0,
    # which takes d0 (0.8); truth 1 has no proposer -> d0. d1 moves on to truth 1 (IoU 0);
    # round 2 changes nothing. d0 holds both truths (IoU 0.8 and 0.3 > 0), d1 none.
    assert authors_matching(np.array([[0.8, 0.3], [0.6, 0.0]])).tolist() == [0, 0]
    # a better proposer displaces: truth 0 takes d1 (0.9) over d0 (0.6)
    assert authors_matching(np.array([[0.6], [0.9]])).tolist() == [1]
    # disjoint pairs: each truth its own detection; an IoU-0 hold is no hold
    assert authors_matching(np.array([[0.9, 0.0], [0.0, 0.7]])).tolist() == [0, 1]
    assert authors_matching(np.array([[0.0]])).tolist() == [-1]


def test_the_quirk_hides_a_miss_that_coco_counts(tmp_path: Path) -> None:
    # mugs A [0,0,4,4] and B [3.5,0,4,4]; d0 = A (0.955): IoU 1 with A, 2/30 with B;
    # d1 = [0,0,2,4] (0.855): IoU 0.5 with A (and with d0, so NMS keeps it), 0 with B.
    # Matching: A takes d0; B, with no positive proposer, goes to d0 (IoU 2/30 > 0): no miss.
    # d0 TP, d1 FP: thresholds 0.00-0.85: p = 0.5, r = 1; 0.86-0.95: p = 1, r = 1.
    # AP50 = (0.5 + 100) / 101. COCO: B missed, recall 1/2 at precision 1 -> 51/101.
    gt = truth([(A, 1), ([3.5, 0, 4, 4], 1)])
    results = [det(1, A, 1, 0.955), det(1, [0, 0, 2, 4], 1, 0.855)]
    path = tmp_path / "gt.json"
    path.write_text(json.dumps(gt))
    assert pooled_metrics(gt, results, SIZE)["pooled_ap50"] == pytest.approx(100.5 / 101)
    assert coco_metrics(path, results, SIZE)["AP50"] == pytest.approx(51 / 101, abs=1e-6)


def test_evaluate_writes_the_pooled_metric_beside_coco(smoke_store: Path, smoke_detector: Path,
                                                      tmp_path: Path) -> None:
    out = tmp_path / "metrics.json"
    res = CliRunner().invoke(app, ["evaluate", "--checkpoint", str(smoke_detector),
                                   "--store", str(smoke_store), "--out", str(out)])
    assert res.exit_code == 0, res.output
    assert "pooled AP50" in res.output
    m = json.loads(out.read_text())
    assert {"AP", "AP50", "AP75", "per_class"} <= set(m)  # COCO's keys unchanged
    assert all(0.0 <= m[k] <= 1.0 for k in ("pooled_ap50", "pooled_ap75", "pooled_ap"))


def test_report_shows_pooled_columns_where_rows_have_them() -> None:
    coco = {"AP": 0.1, "AP50": 0.2, "AP75": 0.05, "APs": 0.0, "APm": 0.1, "APl": 0.3}
    table = markdown_table(summarise({
        "multi-frame": [{**coco, "pooled_ap50": 0.4, "pooled_ap75": 0.1, "pooled_ap": 0.2}],
        "interactron": [coco]}))  # metrics stored before the pooled metric existed
    header, _, mf, ia = table.splitlines()[:4]
    assert "pooled AP50 | pooled AP | paper AP50" in header
    assert "| 0.400 | 0.200 |" in mf and "| – | – |" in ia
