"""What the other views can tell about frame 0, given a perfect mapping between views.

    python -m interactron.experiments view_ceiling [--store data/cpu_val] [--depth-sensor 0.3]
        [--out FILE.json]

An oracle of the views, not a method: it reads the labels of every state of each task's tree. A
frame-0 object is *confirmed* by a set of views when the frozen detector detects it in one of
them (same class, IoU ≥ 0.5, score ≥ 0.3: the rule of :mod:`interactron.options.reach`, matched
through the stored instance ids). A perfect mapping then marks the frame-0 query that overlaps
the object best (IoU ≥ 0.5) with the object's class. Three sets of views: the evaluation's
random trajectory of each task (P_rand, as the view teacher sees it), the trajectory confirming
the most frame-0 misses (ties: the most objects; a perfect explorer), and every state of the
tree.

Rows, AP50 gain over the frozen detector with the paired-bootstrap 95 % interval over tasks:
- ``rescore``: the marked pairs' logits raised by 2, nothing else changed (the information's
  worth when it is used directly);
- ``step``: one SGD step of θ on the view teacher's loss (``methods/view_teacher.py``) whose
  class-level vouching is replaced by the marks (a perfect-mapping view teacher);
- ``geometric mapping``: the same marks made without labels, the way a method could. Each
  confident later-view detection (score ≥ ``adapt.view_threshold``) of the random trajectory
  is matched to frame 0 through the two camera poses: every frame-0 query box of that class
  (score ≥ 0.05) is back-projected as an upright rectangle at 40 depths (0.3–10 m) and
  projected into the later view; among the queries whose best projection overlaps the
  detection with IoU ≥ 0.3, the highest-scoring one is marked;
- ``perfect association, own classes``: the random trajectory's (or the best trajectory's,
  or the whole tree's) detections (score ≥ the view teacher's threshold, or ≥ 0.3)
  associated with frame 0 through the instance ids, but marking the class the detector gave
  them, not the object's: what a label-free mapping could reach at best (the perfect mapping
  above also knows which detections are right);
- ``--depth-sensor``: the geometric mapping with each frame-0 box standing only near the depth
  a depth sensor reads under it (frame 0 rendered again by the store's simulator);
- references: the view teacher itself (class-level vouching from the random trajectory, its
  own step size), and the frame-0 truth rescored (its true pairs up, its false pairs down);
  the truth's own step is the ``headroom`` experiment's oracle.

The marks are made in :mod:`interactron.experiments.views`; every row is one row of the
result (``name``: the views and the use; ``metric``: AP50, or its gain in points).
"""

from __future__ import annotations

import time

import numpy as np
import torch
from tqdm import tqdm

from interactron.evaluation import open_checkpoint, trajectory_rng
from interactron.experiments.flags import out_path, parser, setup
from interactron.experiments.results import gain_rows, gain_text, new_result, row, write_result
from interactron.experiments.scoring import Scorer
from interactron.experiments.views import (
    associated_marks,
    band_allowed,
    depth_allowed,
    frame0_marks,
    geometric_marks,
    replayer,
    sensed_depth,
    view_step,
)
from interactron.methods.view_teacher import view_targets
from interactron.models.detr.box_ops import cxcywh_to_xyxy
from interactron.options.reach import SCORE, task_table, trajectory_states
from interactron.stats import Matches

BOOST = 2.0  # logits added to a marked pair by ``rescore``
LRS = (0.001, 0.003, 0.01)  # the step's sizes (the view teacher's own: 0.003)


def main() -> None:
    ap = parser("view_ceiling", __doc__, "store", "detector", "resamples", "tasks", "out",
                "threads")
    ap.add_argument("--floor-band", default="", metavar="LO,HI",
                    help="geometric mapping: try only depths within LO..HI x the depth where "
                         "the box's bottom ray meets the floor (e.g. 0.45,1.15; default: all)")
    ap.add_argument("--depth-sensor", default="", metavar="TOL[,TOL...]",
                    help="geometric mapping also with a depth sensor: each frame-0 box stands "
                         "only at depths within a factor 1+TOL of its sensed depth (frame 0's "
                         "depth rendered again by the store's simulator; e.g. 0.15,0.3)")
    ap.add_argument("--percentile", type=float, default=30.0,
                    help="--depth-sensor: a box's depth is this percentile of its pixels' depths")
    ap.add_argument("--pick", default="score", metavar="RULE[,RULE...]",
                    help="geometric mapping: mark the highest-scoring candidate (score) or the "
                         "best-overlapping one (overlap); several: one row set each")
    ap.add_argument("--geometric-only", action="store_true",
                    help="skip the perfect-mapping rows (no tree-wide labels read; faster)")
    args = setup(ap.parse_args())
    try:
        tolerances = [float(x) for x in args.depth_sensor.split(",") if x]
    except ValueError:
        ap.error(f"--depth-sensor takes tolerances such as 0.15,0.3, not {args.depth_sensor!r}")
    picks = args.pick.split(",")
    if set(picks) - {"score", "overlap"}:
        ap.error(f"--pick takes score and/or overlap, not {args.pick!r}")
    t_start = time.perf_counter()
    method, store, cache = open_checkpoint(args.detector, args.store, "test", "view-teacher",
                                           other_scenes=True)
    method.eval()
    det, a = method.detector, method.cfg.adapt
    theta = {k: v.detach() for k, v in method.theta().items()}
    size, depth = store.image_size, cache.depth
    views = ("random trajectory", "best trajectory", "whole tree")
    logits0, boxes0, memory0, true_pairs = [], [], [], []
    mappings = {("geometric mapping" + ("" if p == "score" else ", best overlap")
                 + ("" if t is None else f", depth ±{t:.0%}")): (t, p)
                for t in (None, *tolerances) for p in picks}
    oracle_views = () if args.geometric_only else views
    associations = {(f"perfect association, own classes (score >= {t:g})"
                     + {"random": "", "best": ", best trajectory", "tree": ", whole tree"}[of]
                     ): (t, of)
                    for of in ("random", *(() if args.geometric_only else ("best", "tree")))
                    for t in sorted({a.view_threshold, SCORE}, reverse=True)}
    marks: dict[str, list[torch.Tensor]] = {v: [] for v in (*oracle_views, *associations,
                                                            *mappings)}
    right = dict.fromkeys(mappings, 0)  # marks on a true (query, class) pair
    sensor = replayer(store) if tolerances else None
    counts = {v: np.zeros(2, dtype=np.int64) for v in views}  # misses, objects confirmed
    teacher: list[tuple[torch.Tensor, torch.Tensor]] = []  # the view teacher's own targets
    own: list[tuple[torch.Tensor, torch.Tensor]] = []  # frame 0's confident detections alone
    n_objects = n_missed = 0
    band = tuple(float(x) for x in args.floor_band.split(",")) if args.floor_band else None
    n_tasks = min(args.tasks or cache.num_tasks, cache.num_tasks)
    for task in tqdm(range(n_tasks), desc="views of every task"):
        frames = cache.gather([task], [[0]])
        with torch.no_grad():
            out = method.decode(theta, frames, per_task=False)
        lg, bx = out["logits"][0, 0], out["boxes"][0, 0]
        logits0.append(lg), boxes0.append(bx), memory0.append(frames)
        rec = store.task("test", task)
        truth_boxes, cats, *_ = rec.file.truth(0)
        obj_marks, true = frame0_marks(bx, np.asarray(truth_boxes, dtype=np.float32) / size,
                                       np.asarray(cats), lg.shape[-1])
        true_pairs.append(torch.from_numpy(true))
        rollout = method.rollout(cache, task, trajectory_rng(method.cfg.seed, task))
        with torch.no_grad():
            seen = method.decode(theta, cache.gather([task], [rollout]), per_task=False)
        teacher.append(view_targets(seen["logits"][0], a.view_threshold, a.view_floor))
        own.append(view_targets(lg[None], a.view_threshold, a.view_floor))
        poses = rec.poses[rollout]
        xyxy0 = cxcywh_to_xyxy(bx) * size
        sensed = None if sensor is None else sensed_depth(sensor(rec), xyxy0, args.percentile)
        for name, (tol, pick) in mappings.items():
            allowed = (depth_allowed(sensed, tol) if tol is not None else
                       band_allowed(xyxy0, method.cfg.sim, size, band) if band else None)
            mk = geometric_marks(seen["logits"][0].sigmoid(), seen["boxes"][0], poses,
                                 method.cfg.sim, size, a.view_threshold, allowed, pick)
            marks[name].append(mk)
            right[name] += int((mk[torch.from_numpy(true)] > 0).sum())
        for name, (t, of) in associations.items():
            if of == "random":
                marks[name].append(associated_marks(seen["logits"][0].sigmoid(),
                                                    seen["boxes"][0], rec, rollout, bx, t, size))
        if args.geometric_only:
            n_objects += len(cats)
            continue
        table = task_table(store, "test", cache, det, task, keep_outputs=True)
        missed, found = table["missed"], table["found"]
        n_objects, n_missed = n_objects + len(missed), n_missed + int(missed.sum())
        every = trajectory_states(table["transitions"], depth)  # (T, depth)
        confirmed = found[every].any(1)  # (T, objects)
        best = int(np.lexsort((-confirmed.sum(1), -confirmed[:, missed].sum(1)))[0])
        tree = table["outputs"]  # the frozen detector on every state (θ is the detector's)
        for name, (t, of) in associations.items():
            if of != "random":
                states = (list(range(rec.num_states)) if of == "tree"
                          else [0, *every[best].tolist()])
                marks[name].append(associated_marks(tree["logits"][states].sigmoid(),
                                                    tree["boxes"][states], rec, states, bx, t,
                                                    size))
        for v, states in zip(views, (rollout[1:], list(every[best]),
                                     list(range(1, len(found)))), strict=True):
            hit = found[states].any(0) if len(found[0]) else np.zeros(0, dtype=bool)
            counts[v] += (int(hit[missed].sum()), int(hit.sum()))
            marks[v].append(obj_marks[torch.from_numpy(hit)].amax(0) if hit.any()
                            else torch.zeros_like(lg))
    logits, boxes = torch.stack(logits0), torch.stack(boxes0)
    scorer = Scorer(store, resamples=args.resamples)

    def matches(lg: torch.Tensor, bx: torch.Tensor) -> Matches:
        return scorer.outputs(det, lg, bx)

    frozen = matches(logits, boxes)
    result = new_result("view_ceiling", [args.store, args.detector], method.cfg.to_dict(),
                        objects=n_objects, missed=n_missed)
    scenes = store.root.name

    def add(views_of: str, use: str, m: Matches) -> None:
        gain = scorer.gain(m, frozen)
        name = f"{views_of}: {use}"
        result.rows.append(row(name, scenes, "AP50", float(m.ap()["AP50"][0]), views=views_of,
                               use=use))
        result.rows.extend(gain_rows(name, scenes, gain, views=views_of, use=use))
        print(f"{views_of:18s} {use:44s} {gain_text(gain)}", flush=True)

    def stepped(targets_of, lr: float) -> Matches:
        """θ after one SGD step on each task's loss ``targets_of(task)`` -> (target, weight)."""
        outs = [view_step(method, theta, frames, *targets_of(task), lr)
                for task, frames in enumerate(memory0)]
        return matches(torch.stack([o[0] for o in outs]), torch.stack([o[1] for o in outs]))

    missed_text = "" if args.geometric_only else f", {n_missed} missed by the frozen detector"
    print(f"{args.store}: {n_tasks} tasks, {n_objects} frame-0 objects{missed_text} "
          f"(AP50 {frozen.ap()['AP50'][0]:.3f})")
    for v in oracle_views:
        print(f"  {v}: confirms {counts[v][1]} objects ({counts[v][1] / n_objects:.1%}), "
              f"{counts[v][0]} misses ({counts[v][0] / max(n_missed, 1):.1%})")
    add(views[0], f"view teacher (class-level), lr {a.view_lr:g}",
        stepped(lambda task: (teacher[task][0], teacher[task][1].clamp_min(a.view_background)),
                a.view_lr))
    for name in mappings:
        total = int((torch.stack(marks[name]) > 0).sum())
        print(f"  {name}: {total} marks, {right[name]} on a true pair "
              f"({right[name] / max(total, 1):.1%})")
    for v in (*oracle_views, *associations, *mappings):
        value = torch.stack(marks[v])
        mk = (value > 0).float()
        add(v, f"rescore: marked pairs +{BOOST:g} logits", matches(logits + BOOST * mk, boxes))
        if v in mappings:
            add(v, "rescore: a marked pair's score raised to its confirmation's",
                matches(torch.maximum(logits, torch.logit(value.clamp(1e-6, 1 - 1e-6))), boxes))

        def marked(task: int, mk=mk) -> tuple[torch.Tensor, torch.Tensor]:
            target, weight = own[task]
            return (torch.maximum(target, mk[task]),
                    torch.maximum(weight, mk[task].amax(1)).clamp_min(a.view_background))

        for lr in LRS:
            add(v, f"step: view-teacher loss on the marks, lr {lr:g}", stepped(marked, lr))
    true = torch.stack(true_pairs).float()
    false = (1 - true) * (logits.sigmoid() >= 0.05)
    add("frame-0 truth", f"rescore: true pairs +{BOOST:g}", matches(logits + BOOST * true, boxes))
    add("frame-0 truth", f"rescore: false pairs (score >= 0.05) -{BOOST:g}",
        matches(logits - BOOST * false, boxes))
    add("frame-0 truth", "rescore: both", matches(logits + BOOST * (true - false), boxes))
    print(f"{time.perf_counter() - t_start:.0f} s")
    result.extra["counts"] = {v: {"misses": int(counts[v][0]), "objects": int(counts[v][1])}
                              for v in oracle_views}
    result.extra["marks"] = {n: {"marks": int((torch.stack(marks[n]) > 0).sum()),
                                 "true": right[n]} for n in mappings}
    print(f"wrote {write_result(result, out_path(args, args.store))}")


if __name__ == "__main__":
    main()
