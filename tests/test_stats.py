"""The paired bootstrap's AP equals COCO's, and its interval behaves as an interval should."""

from __future__ import annotations

import json

import numpy as np
import pytest

from interactron.coco import coco_metrics
from interactron.stats import Matches, paired_bootstrap, resample_weights


def synthetic(seed: int, n_images: int = 40, n_cats: int = 4, noise: float = 6.0):
    """COCO ground truth and two methods' detections: jittered truths plus false positives."""
    rng = np.random.default_rng(seed)
    gt = {"images": [{"id": i + 1, "width": 128, "height": 128} for i in range(n_images)],
          "categories": [{"id": c + 1, "name": f"c{c}"} for c in range(n_cats)],
          "annotations": []}
    dets: list[list[dict]] = [[], []]
    for i in range(n_images):
        for _ in range(rng.integers(0, 6)):
            x, y = rng.uniform(0, 90, 2)
            w, h = rng.uniform(8, 38, 2)
            c = int(rng.integers(1, n_cats + 1))
            gt["annotations"].append({"id": len(gt["annotations"]) + 1, "image_id": i + 1,
                                      "category_id": c, "bbox": [x, y, w, h], "area": w * h,
                                      "iscrowd": 0})
            for m, found in enumerate((0.8, 0.6)):
                if rng.random() < found:
                    j = rng.normal(0, noise * (1 + m), 4)
                    dets[m].append({"image_id": i + 1, "category_id": c, "score":
                                    float(rng.uniform(0.2, 1.0)),
                                    "bbox": [x + j[0], y + j[1], max(1.0, w + j[2]),
                                             max(1.0, h + j[3])]})
        for m in range(2):
            for _ in range(rng.integers(0, 4)):
                x, y = rng.uniform(0, 90, 2)
                dets[m].append({"image_id": i + 1, "category_id": int(rng.integers(1, n_cats + 1)),
                                "score": float(rng.uniform(0, 0.7)),
                                "bbox": [x, y, float(rng.uniform(5, 30)),
                                         float(rng.uniform(5, 30))]})
    return gt, dets


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_ap_equals_coco(tmp_path, seed):
    gt, dets = synthetic(seed)
    path = tmp_path / "gt.json"
    path.write_text(json.dumps(gt))
    for d in dets:
        ref = coco_metrics(path, d, 640)  # 640 px: COCO's own area ranges
        ours = Matches(gt, d).ap()
        for k in ("AP", "AP50", "AP75"):
            assert ours[k][0] == pytest.approx(ref[k], abs=1e-9), k


def test_weights_equal_repeated_images(tmp_path):
    """A resample's AP is the AP of the images it holds, each as often as it was drawn."""
    gt, dets = synthetic(3, n_images=12)
    w = resample_weights(12, 1, seed=5)[0]
    images, annotations, results, new_id = [], [], [], 0
    for i, count in enumerate(w.astype(int)):
        for _ in range(count):
            new_id += 1
            images.append({"id": new_id, "width": 128, "height": 128})
            annotations += [{**a, "id": len(annotations) + k + 1, "image_id": new_id}
                            for k, a in enumerate(a for a in gt["annotations"]
                                                  if a["image_id"] == i + 1)]
            results += [{**r, "image_id": new_id} for r in dets[0] if r["image_id"] == i + 1]
    rep = {"images": images, "categories": gt["categories"], "annotations": annotations}
    path = tmp_path / "rep.json"
    path.write_text(json.dumps(rep))
    ref = coco_metrics(path, results, 640)
    ours = Matches(gt, dets[0]).ap(w[None])
    for k in ("AP50", "AP"):
        assert ours[k][0] == pytest.approx(ref[k], abs=2e-3), k  # ties in score order only


def test_paired_interval():
    gt, dets = synthetic(4, n_images=60)
    a, b = Matches(gt, dets[0]), Matches(gt, dets[1])
    res = paired_bootstrap(a, b, n_resamples=300, seed=0)
    for k, r in res.items():
        assert r["lo"] <= r["gain"] <= r["hi"], k
    assert res["AP50"]["lo"] > 0  # the better method (more, tighter detections) wins clearly
    same = paired_bootstrap(a, a, n_resamples=50)
    assert all(r["lo"] == r["hi"] == r["gain"] == 0 for r in same.values())
    two = paired_bootstrap([a, b], b, n_resamples=100, seed=0)  # two "seeds": the mean's gain
    assert two["AP50"]["gain"] == pytest.approx(res["AP50"]["gain"] / 2)
    # what a Matches keeps of its resamples serves every later call, with any partner
    fresh = paired_bootstrap(Matches(gt, dets[0]), Matches(gt, dets[1]), n_resamples=300, seed=0)
    assert paired_bootstrap(a, b, n_resamples=300, seed=0) == fresh == res
    other = paired_bootstrap(a, b, n_resamples=300, seed=1)  # other resamples: other bounds
    assert other["AP50"]["gain"] == res["AP50"]["gain"] and other != res
    with pytest.raises(ValueError, match="same tasks"):
        paired_bootstrap(a, Matches(gt, dets[1], image_ids=[1, 2, 3]))


def test_a_gain_that_rounds_to_zero_reads_0_0_never_minus_0_0() -> None:
    from interactron.stats import interval_text, points

    assert points(-0.04) == "0.0" and points(0.04) == "0.0" and points(-0.06) == "-0.1"
    assert interval_text({"gain": -0.0004, "lo": -0.006, "hi": 0.0002}) == "0.0 [-0.6, 0.0]"
