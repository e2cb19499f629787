"""What the other views can tell about frame 0, given a perfect mapping between views.

    python -m interactron.experiments view_ceiling [--store data/cpu_val] [--depth-sensor 0.3]
        [--out FILE.json]

An oracle of the views, not a method: it reads the labels of every state of each task's tree. A
frame-0 object is *confirmed* by a set of views when the frozen detector detects it in one of
them (same class, IoU ≥ 0.5, score ≥ 0.3: the rule of :mod:`interactron.data.reach`, matched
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
  confident later-view detection (score ≥ ``view_teacher.threshold``) of the random trajectory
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
from typing import Any

import numpy as np
import torch
from tqdm import tqdm

from interactron.data.features import FeatureCache
from interactron.data.reach import SCORE, task_table, trajectory_states
from interactron.data.store import Store
from interactron.evaluation import open_checkpoint, trajectory_rng
from interactron.experiments.flags import out_path, parser, setup
from interactron.experiments.results import (
    Result,
    gain_rows,
    gain_text,
    new_result,
    row,
    write_result,
)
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
from interactron.models.detr.box_ops import cxcywh_to_xyxy
from interactron.models.view_loss import view_targets
from interactron.stats import Matches

BOOST = 2.0  # logits added to a marked pair by ``rescore``
LRS = (0.001, 0.003, 0.01)  # the step's sizes (the view teacher's own: 0.003)


VIEWS = ("random trajectory", "best trajectory", "whole tree")  # the perfect mapping's views


def mappings_of(tolerances: list[float], picks: list[str]
                ) -> dict[str, tuple[float | None, str]]:
    """The geometric mappings' row names -> (depth-sensor tolerance, None: no sensor; the
    candidate picked: ``score`` or ``overlap``)."""
    return {("geometric mapping" + ("" if p == "score" else ", best overlap")
             + ("" if t is None else f", depth ±{t:.0%}")): (t, p)
            for t in (None, *tolerances) for p in picks}


def associations_of(threshold: float, geometric_only: bool) -> dict[str, tuple[float, str]]:
    """The perfect associations' row names -> (score threshold, the views: ``random``,
    ``best`` or ``tree``); ``geometric_only``: the random trajectory's alone."""
    return {(f"perfect association, own classes (score >= {t:g})"
             + {"random": "", "best": ", best trajectory", "tree": ", whole tree"}[of]): (t, of)
            for of in ("random", *(() if geometric_only else ("best", "tree")))
            for t in sorted({threshold, SCORE}, reverse=True)}


class ViewPass:
    """One pass over the tasks: frame 0's outputs, the view teacher's targets and every set of
    marks of each task (:meth:`task`), then every row scored from them (:meth:`score`)."""

    def __init__(self, method: Any, store: Store, cache: FeatureCache,
                 mappings: dict[str, tuple[float | None, str]],
                 associations: dict[str, tuple[float, str]], geometric_only: bool,
                 band: tuple[float, float] | None, sensor: Any, percentile: float) -> None:
        self.method, self.store, self.cache, self.a = method, store, cache, method.cfg.view_teacher
        self.theta = {k: v.detach() for k, v in method.theta().items()}
        self.mappings, self.associations, self.geometric_only = (mappings, associations,
                                                                  geometric_only)
        self.oracle_views = () if geometric_only else VIEWS
        self.band, self.sensor, self.percentile = band, sensor, percentile
        self.logits0: list[torch.Tensor] = []
        self.boxes0: list[torch.Tensor] = []
        self.memory0: list[Any] = []
        self.true_pairs: list[torch.Tensor] = []
        self.marks: dict[str, list[torch.Tensor]] = {
            v: [] for v in (*self.oracle_views, *associations, *mappings)}
        self.right = dict.fromkeys(mappings, 0)  # marks on a true (query, class) pair
        self.counts = {v: np.zeros(2, dtype=np.int64) for v in VIEWS}  # misses, objects
        self.teacher: list[tuple[torch.Tensor, torch.Tensor]] = []  # the view teacher's own
        self.own: list[tuple[torch.Tensor, torch.Tensor]] = []  # frame 0's confident ones
        self.n_objects = self.n_missed = 0

    def task(self, task: int) -> None:
        """Gather ``task``: frame 0, its random trajectory's views and every mark."""
        method, cache, a, size = self.method, self.cache, self.a, self.store.image_size
        frames = cache.gather([task], [[0]])
        with torch.no_grad():
            out = method.decode(self.theta, frames, per_task=False)
        lg, bx = out["logits"][0, 0], out["boxes"][0, 0]
        self.logits0.append(lg), self.boxes0.append(bx), self.memory0.append(frames)
        rec = self.store.task("test", task)
        truth_boxes, cats, *_ = rec.file.truth(0)
        obj_marks, true = frame0_marks(bx, np.asarray(truth_boxes, dtype=np.float32) / size,
                                       np.asarray(cats), lg.shape[-1])
        self.true_pairs.append(torch.from_numpy(true))
        rollout = method.rollout(cache, task, trajectory_rng(method.cfg.seed, task))
        with torch.no_grad():
            seen = method.decode(self.theta, cache.gather([task], [rollout]), per_task=False)
        self.teacher.append(view_targets(seen["logits"][0], a.threshold, a.floor))
        self.own.append(view_targets(lg[None], a.threshold, a.floor))
        self._geometric(rec, rec.poses[rollout], seen, bx, true)
        for name, (t, of) in self.associations.items():
            if of == "random":
                self.marks[name].append(associated_marks(seen["logits"][0].sigmoid(),
                                                         seen["boxes"][0], rec, rollout, bx, t,
                                                         size))
        if self.geometric_only:
            self.n_objects += len(cats)
            return
        self._oracle(task, rec, rollout, bx, lg, obj_marks)

    def _geometric(self, rec: Any, poses: np.ndarray, seen: dict[str, torch.Tensor],
                   bx: torch.Tensor, true: np.ndarray) -> None:
        """The marks of every geometric mapping of one task (``seen``: its random
        trajectory's outputs, ``poses`` their camera poses)."""
        size, sim = self.store.image_size, self.method.cfg.sim
        xyxy0 = cxcywh_to_xyxy(bx) * size
        sensed = (None if self.sensor is None
                  else sensed_depth(self.sensor(rec), xyxy0, self.percentile))
        for name, (tol, pick) in self.mappings.items():
            allowed = (depth_allowed(sensed, tol) if tol is not None else
                       band_allowed(xyxy0, sim, size, self.band) if self.band else None)
            mk = geometric_marks(seen["logits"][0].sigmoid(), seen["boxes"][0], poses, sim,
                                 size, self.a.threshold, allowed, pick)
            self.marks[name].append(mk)
            self.right[name] += int((mk[torch.from_numpy(true)] > 0).sum())

    def _oracle(self, task: int, rec: Any, rollout: list[int], bx: torch.Tensor,
                lg: torch.Tensor, obj_marks: torch.Tensor) -> None:
        """The marks that read the tree's labels: the perfect mapping's on each of
        :data:`VIEWS` and the associations over the best trajectory and the whole tree."""
        table = task_table(self.store, "test", self.cache, self.method.detector, task,
                           keep_outputs=True)
        missed, found = table["missed"], table["found"]
        self.n_objects, self.n_missed = self.n_objects + len(missed), (self.n_missed
                                                                       + int(missed.sum()))
        every = trajectory_states(table["transitions"], self.cache.depth)  # (T, depth)
        confirmed = found[every].any(1)  # (T, objects)
        best = int(np.lexsort((-confirmed.sum(1), -confirmed[:, missed].sum(1)))[0])
        tree = table["outputs"]  # the frozen detector on every state (θ is the detector's)
        for name, (t, of) in self.associations.items():
            if of != "random":
                states = (list(range(rec.num_states)) if of == "tree"
                          else [0, *every[best].tolist()])
                self.marks[name].append(associated_marks(
                    tree["logits"][states].sigmoid(), tree["boxes"][states], rec, states, bx, t,
                    self.store.image_size))
        for v, states in zip(VIEWS, (rollout[1:], list(every[best]), list(range(1, len(found)))),
                             strict=True):
            hit = found[states].any(0) if len(found[0]) else np.zeros(0, dtype=bool)
            self.counts[v] += (int(hit[missed].sum()), int(hit.sum()))
            self.marks[v].append(obj_marks[torch.from_numpy(hit)].amax(0) if hit.any()
                                 else torch.zeros_like(lg))

    def score(self, result: Result, scorer: Scorer, header: str) -> None:
        """Every row into ``result`` (and printed, after ``header``: the store and tasks)."""
        method, theta, a, det = self.method, self.theta, self.a, self.method.detector
        logits, boxes = torch.stack(self.logits0), torch.stack(self.boxes0)
        frozen = scorer.outputs(det, logits, boxes)
        scenes, n_objects, n_missed = self.store.root.name, self.n_objects, self.n_missed

        def add(views_of: str, use: str, m: Matches) -> None:
            gain = scorer.gain(m, frozen)
            name = f"{views_of}: {use}"
            result.rows.append(row(name, scenes, "AP50", float(m.ap()["AP50"][0]),
                                   views=views_of, use=use))
            result.rows.extend(gain_rows(name, scenes, gain, views=views_of, use=use))
            print(f"{views_of:18s} {use:44s} {gain_text(gain)}", flush=True)

        def stepped(targets_of, lr: float) -> Matches:
            """θ after one SGD step on each task's loss ``targets_of(task)`` -> (target,
            weight)."""
            outs = [view_step(method, theta, frames, *targets_of(task), lr)
                    for task, frames in enumerate(self.memory0)]
            return scorer.outputs(det, torch.stack([o[0] for o in outs]),
                                  torch.stack([o[1] for o in outs]))

        missed_text = "" if self.geometric_only else f", {n_missed} missed by the frozen detector"
        print(f"{header}, {n_objects} frame-0 objects{missed_text} "
              f"(AP50 {frozen.ap()['AP50'][0]:.3f})")
        for v in self.oracle_views:
            c = self.counts[v]
            print(f"  {v}: confirms {c[1]} objects ({c[1] / n_objects:.1%}), "
                  f"{c[0]} misses ({c[0] / max(n_missed, 1):.1%})")
        add(VIEWS[0], f"view teacher (class-level), lr {a.lr:g}",
            stepped(lambda task: (self.teacher[task][0],
                                  self.teacher[task][1].clamp_min(a.background)),
                    a.lr))
        for name in self.mappings:
            total = int((torch.stack(self.marks[name]) > 0).sum())
            print(f"  {name}: {total} marks, {self.right[name]} on a true pair "
                  f"({self.right[name] / max(total, 1):.1%})")
        for v in (*self.oracle_views, *self.associations, *self.mappings):
            value = torch.stack(self.marks[v])
            mk = (value > 0).float()
            add(v, f"rescore: marked pairs +{BOOST:g} logits",
                scorer.outputs(det, logits + BOOST * mk, boxes))
            if v in self.mappings:
                add(v, "rescore: a marked pair's score raised to its confirmation's",
                    scorer.outputs(det, torch.maximum(
                        logits, torch.logit(value.clamp(1e-6, 1 - 1e-6))), boxes))

            def marked(task: int, mk=mk) -> tuple[torch.Tensor, torch.Tensor]:
                target, weight = self.own[task]
                return (torch.maximum(target, mk[task]),
                        torch.maximum(weight, mk[task].amax(1)).clamp_min(a.background))

            for lr in LRS:
                add(v, f"step: view-teacher loss on the marks, lr {lr:g}", stepped(marked, lr))
        true = torch.stack(self.true_pairs).float()
        false = (1 - true) * (logits.sigmoid() >= 0.05)
        for use, shift in ((f"rescore: true pairs +{BOOST:g}", true),
                           (f"rescore: false pairs (score >= 0.05) -{BOOST:g}", -false),
                           ("rescore: both", true - false)):
            add("frame-0 truth", use, scorer.outputs(det, logits + BOOST * shift, boxes))
        result.extra["counts"] = {v: {"misses": int(self.counts[v][0]),
                                      "objects": int(self.counts[v][1])}
                                  for v in self.oracle_views}
        result.extra["marks"] = {n: {"marks": int((torch.stack(self.marks[n]) > 0).sum()),
                                     "true": self.right[n]} for n in self.mappings}


def measure(store_path: str, detector: str, resamples: int = 1000, tasks: int = 0,
            band: tuple[float, float] | None = None, tolerances: tuple[float, ...] = (),
            percentile: float = 30.0, picks: tuple[str, ...] = ("score",),
            geometric_only: bool = False) -> Result:
    """Every row of the module docstring on the first ``tasks`` (0: all) of ``store_path``'s
    test split with the frozen ``detector``; the flags of :func:`main` as arguments."""
    t_start = time.perf_counter()
    method, store, cache = open_checkpoint(detector, store_path, "test", "view-teacher",
                                           other_scenes=True)
    method.eval()
    views = ViewPass(method, store, cache, mappings_of(list(tolerances), list(picks)),
                     associations_of(method.cfg.view_teacher.threshold, geometric_only),
                     geometric_only, band, replayer(store) if tolerances else None, percentile)
    n_tasks = min(tasks or cache.num_tasks, cache.num_tasks)
    for task in tqdm(range(n_tasks), desc="views of every task"):
        views.task(task)
    result = new_result("view_ceiling", [store_path, detector], method.cfg.to_dict(),
                        objects=views.n_objects, missed=views.n_missed)
    views.score(result, Scorer(store, resamples=resamples), f"{store_path}: {n_tasks} tasks")
    print(f"{time.perf_counter() - t_start:.0f} s")
    return result


def main(argv: list[str] | None = None) -> None:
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
    args = setup(ap.parse_args(argv))
    try:
        tolerances = tuple(float(x) for x in args.depth_sensor.split(",") if x)
    except ValueError:
        ap.error(f"--depth-sensor takes tolerances such as 0.15,0.3, not {args.depth_sensor!r}")
    picks = tuple(args.pick.split(","))
    if set(picks) - {"score", "overlap"}:
        ap.error(f"--pick takes score and/or overlap, not {args.pick!r}")
    band = tuple(float(x) for x in args.floor_band.split(",")) if args.floor_band else None
    result = measure(args.store, args.detector, args.resamples, args.tasks, band, tolerances,
                     args.percentile, picks, args.geometric_only)
    print(f"wrote {write_result(result, out_path(args, args.store))}")


if __name__ == "__main__":
    main()
