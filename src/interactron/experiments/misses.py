"""The miss ledger: what the frozen detector's frame-0 misses are, and how many the views mend.

    python -m interactron.experiments misses [--store data/cpu_val] [--detector DIR]
        [--seed 0] [--tasks N] [--out FILE.json]

A frame-0 object is *missed* when the frozen detector has no same-class detection of it with
IoU ≥ 0.5 and score ≥ 0.3 (the rule of :mod:`interactron.data.reach`). No method is trained:
it reads the store's test split (every state of each task's tree, with its labels) and the
detector. Over every task, of the misses it counts a funnel, for two sets of views: a random
trajectory of each task (one, drawn as evaluation's random policy draws it,
:func:`interactron.evaluation.trajectory_rng` of ``--seed``) and every state of the tree:

- *better shown*: a later view shows the object better than frame 0 does: 1.5× its visible
  pixels, or no longer truncated, or no longer occluded;
- *detected in a view*: of those, the detector finds it in one such view (its class, IoU ≥ 0.5,
  score ≥ the view teacher's threshold);
- *liftable*: of those, one of frame 0's queries has a box at IoU ≥ 0.5 with the truth, whatever
  its class score: a rescoring of frame 0 could lift it.

Each miss also falls into one category, the first that fits: *small* (visible pixels below
COCO's small bound, 32² px at 640 px scaled to the image: 6.4² ≈ 41 px at 128 px), *truncated*,
*occluded*, *confused* (a detection of another class at IoU ≥ 0.5, score ≥ 0.3), *none*.

The store records no occlusion or truncation, only each object's box around its visible pixels
and their count, so both are derived: *truncated* is a box touching the image border;
*occluded* is a visible fraction below 0.6, the visible fraction being the box's fill (visible
pixels / box area) over its category's unoccluded fill (the 90th percentile of that category's
fill in the untruncated views measured), capped at 1.

Rows (counts, and shares of the misses) for the misses, each step of the funnel and each
category; a table is printed and a figure (the categories stacked, the funnel) is written beside
the result, with its name and ``.png``.
"""

from __future__ import annotations

import collections
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch
from tqdm import tqdm

from interactron.coco import area_ranges
from interactron.data.features import build_cache
from interactron.data.reach import IOU, LARGER, SCORE, detected, task_table
from interactron.data.store import Store
from interactron.data.tree import follow
from interactron.evaluation import trajectory_rng
from interactron.experiments.flags import out_path, parser, setup
from interactron.experiments.results import Result, new_result, read_result, row, write_result
from interactron.methods import load_method
from interactron.models.detr.box_ops import cxcywh_to_xyxy, pairwise_iou

CATEGORIES = ("small", "truncated", "occluded", "confused", "none")
VIEWS = ("random trajectory", "whole tree")
FUNNEL = ("better shown", "detected in a view", "liftable query")
OCCLUDED = 0.6  # visible fraction below which an object counts as occluded
UNOCCLUDED_PERCENTILE = 90  # of a category's fill in untruncated views: its unoccluded fill


@dataclass
class Ledger:
    """One task's frame-0 objects (J of them) followed through its S states."""

    missed: np.ndarray  # (J,) bool: missed by the detector at frame 0
    cats: np.ndarray  # (J,) int: their categories
    present: np.ndarray  # (S, J) bool: visible in state s
    boxes: np.ndarray  # (S, J, 4) xyxy pixels (0 where absent)
    areas: np.ndarray  # (S, J) visible pixels (0 where absent)
    seen: np.ndarray  # (S, J) bool: detected in state s at the view threshold
    near_query: np.ndarray  # (J,) bool: a frame-0 query box at IoU ≥ 0.5 with the truth
    confused: np.ndarray  # (J,) bool: a frame-0 detection of another class on it
    random: list[int]  # the random trajectory's states, frame 0 first


def iou(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """(N, M) IoU of xyxy boxes."""
    if not len(a) or not len(b):
        return np.zeros((len(a), len(b)))
    return pairwise_iou(torch.as_tensor(a, dtype=torch.float64),
                        torch.as_tensor(b, dtype=torch.float64))[0].numpy()


def truncated(boxes: np.ndarray, image_size: int) -> np.ndarray:
    """(...,) whether each xyxy box (pixel edges) touches the image border."""
    return (boxes[..., :2] <= 0).any(-1) | (boxes[..., 2:] >= image_size).any(-1)


def fill(boxes: np.ndarray, areas: np.ndarray) -> np.ndarray:
    """Visible pixels over box area (0 for an empty box)."""
    box = (boxes[..., 2] - boxes[..., 0]) * (boxes[..., 3] - boxes[..., 1])
    return np.where(box > 0, areas / np.maximum(box, 1e-9), 0.0)


def unoccluded_fill(ledgers: list[Ledger], n_categories: int, image_size: int) -> np.ndarray:
    """(C,) each category's fill when unoccluded: a high percentile of its fill over the
    untruncated views of ``ledgers`` (1 for a category never seen so)."""
    fills: list[list[float]] = [[] for _ in range(n_categories)]
    for led in ledgers:
        ok = led.present & ~truncated(led.boxes, image_size)
        for s, j in zip(*np.nonzero(ok), strict=True):
            fills[led.cats[j]].append(float(fill(led.boxes[s, j], led.areas[s, j])))
    return np.array([np.percentile(f, UNOCCLUDED_PERCENTILE) if f else 1.0 for f in fills])


def occluded(led: Ledger, reference: np.ndarray) -> np.ndarray:
    """(S, J) whether each object's visible fraction (fill over its category's unoccluded
    fill, capped at 1) is below :data:`OCCLUDED`."""
    fraction = np.minimum(fill(led.boxes, led.areas) / np.maximum(reference[led.cats], 1e-9), 1)
    return fraction < OCCLUDED


def shown_better(led: Ledger, reference: np.ndarray, image_size: int) -> np.ndarray:
    """(S, J) whether state s shows each object better than frame 0: 1.5× its visible pixels,
    or untruncated where frame 0 truncates it, or unoccluded where frame 0 occludes it."""
    trunc, occ = truncated(led.boxes, image_size), occluded(led, reference)
    larger = led.areas >= LARGER * np.maximum(led.areas[0], 1.0)
    return led.present & (larger | (trunc[0] & ~trunc) | (occ[0] & ~occ))


def categories(led: Ledger, reference: np.ndarray, image_size: int) -> np.ndarray:
    """(J,) each frame-0 object's category index into :data:`CATEGORIES`, the first that fits."""
    small = led.areas[0] < area_ranges(image_size)[1][1]
    tests = [small, truncated(led.boxes[0], image_size), occluded(led, reference)[0],
             led.confused]
    return np.select(tests, range(len(tests)), default=len(tests))


def task_counts(led: Ledger, reference: np.ndarray, image_size: int) -> collections.Counter:
    """One task's misses, the funnel over both sets of views and the categories (as counted
    by :func:`measure`)."""
    better = shown_better(led, reference, image_size)
    counts: collections.Counter = collections.Counter({"misses": int(led.missed.sum())})
    for views, states in zip(VIEWS, (led.random[1:], list(range(1, len(better)))), strict=True):
        shown = better[states].any(0) & led.missed
        found = (better & led.seen)[states].any(0) & led.missed
        for step, hit in zip(FUNNEL, (shown, found, found & led.near_query), strict=True):
            counts[f"{step}, {views}"] = int(hit.sum())
    kinds = categories(led, reference, image_size)[led.missed]
    counts.update({name: int((kinds == k).sum()) for k, name in enumerate(CATEGORIES)})
    return counts


def ledger(store: Store, cache: Any, detector: Any, task: int, threshold: float, seed: int
           ) -> Ledger:
    """One task's :class:`Ledger`: the detector's misses (:func:`task_table`), its frame-0
    queries and detections, and every state's truth and detections at ``threshold``."""
    table = task_table(store, "test", cache, detector, task, keep_outputs=True)
    rec, out = store.task("test", task), table["outputs"]
    with torch.no_grad():
        dets = [{k: v.numpy() for k, v in d.items()} for d in detector.detections(out)]
    queries = (cxcywh_to_xyxy(out["boxes"][0]).clamp(0, 1) * detector.image_size).numpy()
    boxes0, cats0, ids0, _ = (np.asarray(x) for x in rec.file.truth(0))
    n, j = rec.num_states, len(ids0)
    present, seen = np.zeros((n, j), bool), np.zeros((n, j), bool)
    boxes, areas = np.zeros((n, j, 4)), np.zeros((n, j))
    for s in range(n):
        b, c, ids, a = (np.asarray(x) for x in rec.file.truth(s))
        sure = {k: v[dets[s]["scores"] >= threshold] for k, v in dets[s].items()}
        hit, where = detected(sure, b.astype(float), c), {int(i): k for k, i in enumerate(ids)}
        for col, i in enumerate(ids0):
            if (k := where.get(int(i))) is not None:
                present[s, col], boxes[s, col], areas[s, col], seen[s, col] = True, b[k], a[k], \
                    hit[k]
    d0 = dets[0]
    other = iou(boxes0, d0["boxes"]) >= IOU
    other &= (d0["scores"] >= SCORE)[None] & (cats0[:, None] != d0["labels"][None])
    rng, tree = trajectory_rng(seed, task), table["transitions"]
    walk = follow(tree, [int(rng.integers(0, tree.shape[1])) for _ in range(cache.depth)])
    return Ledger(table["missed"], cats0, present, boxes, areas, seen,
                  (iou(boxes0, queries) >= IOU).any(1), other.any(1), walk)


def measure(store_path: str | Path, detector_path: str | Path, seed: int = 0, tasks: int = 0
            ) -> Result:
    """The ledger of the frozen detector at ``detector_path`` over the test split of the store
    at ``store_path`` (its first ``tasks`` tasks; 0: all): a row per count and per share."""
    store = Store(store_path)
    method = load_method(detector_path).eval()
    cache = build_cache(method.detector, detector_path, store, "test", progress=True)
    threshold = method.cfg.view_teacher.threshold
    n = cache.num_tasks if tasks <= 0 else min(tasks, cache.num_tasks)
    ledgers = [ledger(store, cache, method.detector, t, threshold, seed)
               for t in tqdm(range(n), desc="misses")]
    reference = unoccluded_fill(ledgers, len(store.categories), store.image_size)
    counts: collections.Counter = collections.Counter()
    for led in ledgers:
        counts.update(task_counts(led, reference, store.image_size))
    result = new_result("misses", [store_path, detector_path], method.cfg.to_dict(), tasks=n,
                        view_threshold=threshold, seed=seed,
                        small_area=area_ranges(store.image_size)[1][1])
    names = ["misses", *(f"{s}, {v}" for s in FUNNEL for v in VIEWS), *CATEGORIES]
    for name in names:
        result.rows.append(row(name, store.root.name, "count", counts[name]))
        result.rows.append(row(name, store.root.name, "share of misses",
                               counts[name] / max(counts["misses"], 1)))
    return result


def table_text(result: Result) -> str:
    """The result's counts and shares, one line a row name."""
    value = {(r["name"], r["metric"]): r["value"] for r in result.rows}
    names = list(dict.fromkeys(r["name"] for r in result.rows))
    return "\n".join(f"  {n:42s} {value[n, 'count']:6.0f}  "
                     f"{100 * value[n, 'share of misses']:5.1f} %" for n in names)


LEDGER_COLUMNS = ("misses", "better shown, random trajectory", "better shown, whole tree",
                  "detected in a view, random trajectory", "detected in a view, whole tree",
                  "liftable query, random trajectory", "liftable query, whole tree",
                  *CATEGORIES)


def ledger_table(results: list[Path]) -> str:
    """The markdown ledger of several worlds' results, one row each (the findings' table):
    the misses' count, then each funnel step and category as a share of them."""
    heads = ["misses", *(c.replace("detected in a view", "detected").replace(
        "liftable query", "liftable").replace("random trajectory", "random").replace(
        "better shown", "better").replace("whole tree", "tree") for c in LEDGER_COLUMNS[1:])]
    lines = ["| store | " + " | ".join(heads) + " |", "|---|" + "---|" * len(heads)]
    for path in results:
        result = read_result(path)
        value = {(r["name"], r["metric"]): r["value"] for r in result.rows}
        cells = [f"{value['misses', 'count']:.0f}"] + [
            f"{100 * value[c, 'share of misses']:.0f} %" for c in LEDGER_COLUMNS[1:]]
        lines.append(f"| {Path(result.stores[0]).name} | " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def figure(result: Result, path: Path) -> Path:
    """The categories as one stacked bar and the funnel of both sets of views, to ``path``."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    share = {r["name"]: 100 * r["value"] for r in result.rows if r["metric"] == "share of misses"}
    fig, (left, right) = plt.subplots(1, 2, figsize=(9, 3.6), width_ratios=(1, 3))
    bottom = 0.0
    for name in CATEGORIES:
        left.bar(0, share[name], bottom=bottom, label=name)
        bottom += share[name]
    left.set(xticks=[], xlim=(-0.5, 1.7), ylabel="% of the misses", title="what a miss is")
    left.legend(fontsize=7, loc="center right")
    steps = ("misses", *FUNNEL)
    for k, views in enumerate(VIEWS):
        heights = [share["misses"], *(share[f"{s}, {views}"] for s in FUNNEL)]
        bars = right.bar(np.arange(len(steps)) + 0.4 * (k - 0.5), heights, 0.4, label=views)
        right.bar_label(bars, fmt="%.0f", fontsize=7)
    right.set(xticks=range(len(steps)), xticklabels=steps, title="the funnel")
    right.legend(fontsize=7)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path


def main(argv: list[str] | None = None) -> None:
    ap = parser("misses", __doc__, "store", "detector", "seed", "tasks", "out", "threads")
    ap.add_argument("--table", nargs="+", type=Path, default=None, metavar="RESULT",
                    help="measure nothing: print the markdown ledger of these results")
    args = setup(ap.parse_args(argv))
    if args.table:
        print(ledger_table(args.table), end="")
        return
    path = out_path(args, args.store)
    result = measure(args.store, args.detector, args.seed, args.tasks)
    print(f"{args.store}: {result.extra['tasks']} tasks; the frozen detector's frame-0 misses "
          f"(view threshold {result.extra['view_threshold']:g})")
    print(table_text(result))
    print(f"wrote {write_result(result, path)} and {figure(result, path.with_suffix('.png'))}")


if __name__ == "__main__":
    main()
