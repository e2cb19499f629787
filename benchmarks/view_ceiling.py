"""What the other views can tell about frame 0, given a perfect mapping between views.

    python benchmarks/view_ceiling.py [--store data/cpu_val] [--depth-sensor 0.3] [--out FILE.json]

An oracle of the views, not a method: it reads the labels of every state of each task's tree.
A frame-0 object is *confirmed* by a set of views when the frozen detector detects it in one of
them (same class, IoU ≥ 0.5, score ≥ 0.3: ``methods/reach.py``'s rule, matched through the
stored instance ids). A perfect mapping then marks the frame-0 query that overlaps the object
best (IoU ≥ 0.5) with the object's class. Three sets of views: the evaluation's random
trajectory of each task (P_rand, as the view teacher sees it), the trajectory confirming the
most frame-0 misses (ties: the most objects; a perfect explorer), and every state of the tree.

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
  the truth's own step is ``headroom.py``'s oracle.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np
import torch
import torch.nn.functional as F
from tqdm import tqdm

from interactron.coco import to_coco_results
from interactron.config import SimConfig, build
from interactron.evaluation import open_checkpoint, trajectory_rng
from interactron.methods.reach import SCORE, task_table, trajectory_states
from interactron.methods.view_teacher import view_targets
from interactron.models.detr.box_ops import cxcywh_to_xyxy, pairwise_iou
from interactron.sim import make_simulator
from interactron.sim.base import Pose
from interactron.sim.camera import floor_depth, project_boxes
from interactron.stats import Matches, interval_text, paired_bootstrap

ROOT = Path(__file__).parents[1]
BOOST = 2.0  # logits added to a marked pair by ``rescore``
LRS = (0.001, 0.003, 0.01)  # the step's sizes (the view teacher's own: 0.003)
DEPTHS = np.geomspace(0.3, 10.0, 40)  # the camera depths a frame-0 box is tried at (m)


def depth_overlaps(xyxy0: torch.Tensor, xyxy_k: torch.Tensor, pose0: np.ndarray,
                   pose_k: np.ndarray, sim, size: int) -> torch.Tensor:
    """(Q0, Qk, Z) IoU of each frame-0 pixel box, stood upright at each of ``DEPTHS`` and seen
    from ``pose_k``, with each box of view k (0 where the rectangle falls behind the camera)."""
    shown = torch.from_numpy(np.nan_to_num(project_boxes(
        xyxy0.double().numpy(), pose0, pose_k, sim, size, DEPTHS), nan=-1.0))  # (Q0, Z, 4)
    iou = pairwise_iou(shown.reshape(-1, 4), xyxy_k.double())[0]  # (Q0·Z, Qk)
    return iou.reshape(len(xyxy0), len(DEPTHS), -1).transpose(1, 2)


def frame0_marks(boxes: torch.Tensor, truth_boxes: np.ndarray, cats: np.ndarray,
                 n_classes: int) -> tuple[torch.Tensor, np.ndarray]:
    """(objects, Q, C) one-hot mark of each frame-0 object (its best-overlapping query, its
    class; none below IoU 0.5) and (Q, C) whether a (query, class) pair is a true one."""
    q_n = boxes.shape[0]
    marks = torch.zeros(len(cats), q_n, n_classes)
    true = np.zeros((q_n, n_classes), dtype=bool)
    if len(cats):
        iou = pairwise_iou(cxcywh_to_xyxy(boxes), torch.as_tensor(truth_boxes,
                                                                 dtype=torch.float32))[0]
        best, query = iou.max(0)
        for j, c in enumerate(cats):
            if best[j] >= 0.5:
                marks[j, query[j], int(c)] = 1.0
            true[(iou[:, j] >= 0.5).numpy(), int(c)] = True
    return marks, true


def band_allowed(xyxy0: torch.Tensor, sim, size: int, band: tuple[float, float]
                 ) -> torch.Tensor:
    """(Q, Z) which of ``DEPTHS`` each frame-0 box may stand at: within ``band`` (fractions)
    of the depth where its bottom ray meets the floor."""
    fd = floor_depth(xyxy0.double().numpy(), sim, size)[:, None]
    return torch.from_numpy((fd * band[0] <= DEPTHS) & (fd * band[1] >= DEPTHS))


def sensed_depth(depth: np.ndarray, xyxy0: torch.Tensor, percentile: float) -> np.ndarray:
    """(Q,) each frame-0 box's depth read from a depth frame (H, W): the ``percentile`` of the
    pixels inside it (an object covers part of its box; what lies behind it is farther)."""
    h, w = depth.shape
    out = np.empty(len(xyxy0))
    for i, (x0, y0, x1, y1) in enumerate(xyxy0.round().long().tolist()):
        x0, y0 = min(max(x0, 0), w - 1), min(max(y0, 0), h - 1)
        cell = depth[y0:max(y1, y0 + 1), x0:max(x1, x0 + 1)]
        out[i] = np.percentile(cell, percentile)
    return out


def depth_allowed(sensed: np.ndarray, tolerance: float) -> torch.Tensor:
    """(Q, Z) which of ``DEPTHS`` lie within a factor ``1 + tolerance`` of each box's sensed
    depth (the nearest one always does)."""
    ratio = np.abs(np.log(DEPTHS[None] / sensed[:, None]))
    return torch.from_numpy((ratio <= np.log1p(tolerance)) | (ratio == ratio.min(1, keepdims=True)))


def replayer(store):
    """A function of a stored task giving its frame 0's depth (H, W), rendered again by the
    store's own simulator at the task's scene, episode and start pose (the embedded simulator
    is deterministic; a frame whose boxes differ from the stored ones is refused)."""
    sim = make_simulator(build(SimConfig, store.manifest["identity"]["sim"], str(store.root)))

    def depth_of(rec) -> np.ndarray:
        sim.reset(int(rec.attrs["scene"]), int(rec.attrs["episode"]))
        if not sim.teleport(Pose(*map(float, rec.poses[0]))):
            raise RuntimeError(f"{rec.file.path}: its start pose is not free when replayed")
        obs = sim.observe()
        if not np.array_equal(obs.boxes, rec.file.truth(0)[0]) or obs.depth is None:
            raise RuntimeError(f"{rec.file.path}: replaying frame 0 gives other boxes (or no "
                               "depth): the simulator differs from the store's")
        return obs.depth

    return depth_of


def geometric_marks(probs: torch.Tensor, boxes: torch.Tensor, poses: np.ndarray, sim,
                    size: int, threshold: float, allowed: torch.Tensor | None = None,
                    pick: str = "score") -> torch.Tensor:
    """(Q, C) frame-0 marks from the trajectory's own detections and camera poses (no
    labels): see the module docstring. ``probs`` (F, Q, C), ``boxes`` (F, Q, 4) cxcywh;
    ``allowed`` (Q, Z): the depths of ``DEPTHS`` each frame-0 box may stand at (None: all);
    ``pick``: among the candidates, mark the highest-scoring (``score``) or the best-overlapping
    (``overlap``) one. A mark's value is the best score of the detections that made it."""
    xyxy = (cxcywh_to_xyxy(boxes) * size).double()
    if allowed is None:
        allowed = torch.ones(len(xyxy[0]), len(DEPTHS), dtype=torch.bool)
    marks = torch.zeros_like(probs[0])
    for k in range(1, len(probs)):
        queries, classes = torch.nonzero(probs[k] >= threshold, as_tuple=True)
        if not len(queries):
            continue
        iou = depth_overlaps(xyxy[0], xyxy[k], poses[0], poses[k], sim, size)  # (Q, Q, Z)
        for q, c in zip(queries.tolist(), classes.tolist(), strict=True):
            overlap = (iou[:, q] * allowed).amax(1)  # (Q,) at the best allowed depth
            ok = (overlap >= 0.3) & (probs[0][:, c] >= 0.05)
            if ok.any():
                key = probs[0][:, c] if pick == "score" else overlap.float()
                best = int(torch.where(ok, key, -1.0).argmax())
                marks[best, c] = torch.maximum(marks[best, c], probs[k][q, c])
    return marks


def owners(rec, state: int, boxes: torch.Tensor, size: int, frame0: bool) -> torch.Tensor:
    """(Q,) the stored instance id each query is (-1: none): in the frame to rescore, each
    object's best-overlapping query (IoU ≥ 0.5); in a view, each query's best object."""
    truth_boxes, _, ids, _ = rec.file.truth(state)
    own = torch.full((len(boxes),), -1, dtype=torch.long)
    if len(ids):
        iou = pairwise_iou(cxcywh_to_xyxy(boxes), torch.as_tensor(
            np.asarray(truth_boxes, dtype=np.float32) / size))[0]  # (Q, objects)
        ids = torch.as_tensor(np.asarray(ids, dtype=np.int64))
        if frame0:
            best, query = iou.max(0)
            own[query[best >= 0.5]] = ids[best >= 0.5]
        else:
            best, obj = iou.max(1)
            own[best >= 0.5] = ids[obj[best >= 0.5]]
    return own


def associated_marks(probs: torch.Tensor, boxes: torch.Tensor, rec, states: list[int],
                     boxes0: torch.Tensor, threshold: float, size: int) -> torch.Tensor:
    """(Q, C) frame-0 marks through a perfect association but the detector's own classes:
    each later detection scoring ≥ ``threshold`` on a stored object (IoU ≥ 0.5, any class)
    marks, with its own class, the frame-0 query that best covers the same object (by instance
    id; IoU ≥ 0.5). ``probs`` (F, Q, C) and ``boxes`` (F, Q, 4) of the views ``states``
    (frame 0 first), ``boxes0`` (Q, 4) frame 0's, all cxcywh in [0, 1]."""
    marks = torch.zeros_like(probs[0])
    truth0, _, ids0, _ = rec.file.truth(0)
    if not len(ids0):
        return marks
    iou0 = pairwise_iou(cxcywh_to_xyxy(boxes0), torch.as_tensor(
        np.asarray(truth0, dtype=np.float32) / size))[0]  # (Q, objects)
    best, query = iou0.max(0)  # (two objects may share a query: both then mark it)
    where = {int(i): int(q) for i, b, q in zip(ids0, best, query, strict=True) if b >= 0.5}
    for k, state in enumerate(states[1:], 1):
        seen = owners(rec, state, boxes[k], size, False)
        for q, c in torch.nonzero(probs[k] >= threshold).tolist():
            q0 = where.get(int(seen[q])) if seen[q] >= 0 else None
            if q0 is not None:
                marks[q0, c] = 1.0
    return marks


def frame0_matches(detector, gt: dict, logits: torch.Tensor, boxes: torch.Tensor) -> Matches:
    """Every task's frame-0 detections from (T, Q, ·) outputs, matched to the COCO truth
    ``gt`` of tasks 1..T (image id = task + 1), for paired bootstraps."""
    dets = detector.detections({"logits": logits, "boxes": boxes})
    ids = list(range(1, len(dets) + 1))
    return Matches(gt, to_coco_results(dets, ids), ids)


def view_step(method, theta: dict[str, torch.Tensor], frames, target: torch.Tensor,
              weight: torch.Tensor, lr: float) -> tuple[torch.Tensor, torch.Tensor]:
    """Frame-0 (logits, boxes) of one task after one SGD step of θ on the view teacher's
    loss form (per-query class BCE towards ``target`` (Q, C), weighted by ``weight`` (Q,))."""
    p = {k: v.clone().requires_grad_() for k, v in theta.items()}
    logits = method.decode(p, frames, per_task=False)["logits"][0, 0]
    per_query = F.binary_cross_entropy_with_logits(logits, target, reduction="none")
    grads = torch.autograd.grad((per_query.sum(-1) * weight).sum(), list(p.values()))
    new = {k: v - lr * g for (k, v), g in zip(theta.items(), grads, strict=True)}
    with torch.no_grad():
        out = method.decode(new, frames, per_task=False)
    return out["logits"][0, 0], out["boxes"][0, 0]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--store", default="data/cpu_val")
    ap.add_argument("--detector", default=str(ROOT / "checkpoints" / "cpu" / "detector"))
    ap.add_argument("--resamples", type=int, default=1000)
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
    ap.add_argument("--tasks", type=int, default=0, help="the first N tasks only (0: all)")
    ap.add_argument("--out", type=Path)
    args = ap.parse_args()
    try:
        tolerances = [float(x) for x in args.depth_sensor.split(",") if x]
    except ValueError:
        ap.error(f"--depth-sensor takes tolerances such as 0.15,0.3, not {args.depth_sensor!r}")
    picks = args.pick.split(",")
    if set(picks) - {"score", "overlap"}:
        ap.error(f"--pick takes score and/or overlap, not {args.pick!r}")
    torch.set_num_threads(1)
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
    gt = json.loads(store.coco_path("test_frame0").read_text())

    def matches(lg: torch.Tensor, bx: torch.Tensor) -> Matches:
        return frame0_matches(det, gt, lg, bx)

    frozen = matches(logits, boxes)
    rows: list[dict] = []

    def row(views_of: str, use: str, m: Matches) -> None:
        gain = paired_bootstrap(m, frozen, args.resamples)
        rows.append({"views": views_of, "use": use, "AP50": float(m.ap()["AP50"][0]),
                     **{f"{k}_gain": v for k, v in gain.items()}})
        print(f"{views_of:18s} {use:44s} AP50 {interval_text(gain['AP50'])}  AP "
              f"{interval_text(gain['AP'])}  AP75 {interval_text(gain['AP75'])}", flush=True)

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
    row(views[0], f"view teacher (class-level), lr {a.view_lr:g}",
        stepped(lambda task: (teacher[task][0], teacher[task][1].clamp_min(a.view_background)),
                a.view_lr))
    for name in mappings:
        total = int((torch.stack(marks[name]) > 0).sum())
        print(f"  {name}: {total} marks, {right[name]} on a true pair "
              f"({right[name] / max(total, 1):.1%})")
    for v in (*oracle_views, *associations, *mappings):
        value = torch.stack(marks[v])
        mk = (value > 0).float()
        row(v, f"rescore: marked pairs +{BOOST:g} logits", matches(logits + BOOST * mk, boxes))
        if v in mappings:
            row(v, "rescore: a marked pair's score raised to its confirmation's",
                matches(torch.maximum(logits, torch.logit(value.clamp(1e-6, 1 - 1e-6))), boxes))

        def marked(task: int, mk=mk) -> tuple[torch.Tensor, torch.Tensor]:
            target, weight = own[task]
            return (torch.maximum(target, mk[task]),
                    torch.maximum(weight, mk[task].amax(1)).clamp_min(a.view_background))

        for lr in LRS:
            row(v, f"step: view-teacher loss on the marks, lr {lr:g}", stepped(marked, lr))
    true = torch.stack(true_pairs).float()
    false = (1 - true) * (logits.sigmoid() >= 0.05)
    row("frame-0 truth", f"rescore: true pairs +{BOOST:g}", matches(logits + BOOST * true, boxes))
    row("frame-0 truth", f"rescore: false pairs (score >= 0.05) -{BOOST:g}",
        matches(logits - BOOST * false, boxes))
    row("frame-0 truth", "rescore: both", matches(logits + BOOST * (true - false), boxes))
    print(f"{time.perf_counter() - t_start:.0f} s")
    if args.out:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        args.out.write_text(json.dumps({"store": args.store, "counts": {
            v: {"misses": int(counts[v][0]), "objects": int(counts[v][1])}
            for v in oracle_views}, "marks": {n: {"marks": int((torch.stack(marks[n]) > 0).sum()),
                                                  "true": right[n]} for n in mappings},
            "objects": n_objects, "missed": n_missed, "rows": rows}, indent=1))


if __name__ == "__main__":
    main()
