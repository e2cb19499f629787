"""A learned view association: which frame-0 query is the object a later view detects?

    python -m interactron.experiments view_association [--store data/cpu_val] [--out FILE.json]

The ``view_ceiling`` experiment shows that the frozen detector's detections along a random
trajectory, mapped perfectly back to frame 0, are worth +5.6 AP50 as a rescoring and +2.4 as
one view teacher step on the validation scenes, where the view teacher's class-level mapping
gets +0.4. This probe learns the mapping. Each confident detection of a later view (score ≥
``adapt.view_threshold``) and each frame-0 query of its class (score ≥ 0.02) make a candidate
pair, described by the scores, the geometry through the two camera poses (the best overlap of
the projected frame-0 box over depths, as in
:func:`interactron.experiments.views.geometric_marks`), the decoder embeddings' cosine and the
boxes' sizes. A small MLP is trained on the training tasks' random trajectories to say whether
a pair is the same object (the label: the stored instance ids, as the perfect mapping uses;
training-time information only, like IFGA). On the evaluation store, each detection marks its
most likely frame-0 query when that probability is at least τ; the marks are used as in
``view_ceiling`` (rescore, one view-teacher step), for a grid of τ and step sizes, each scored
against the frozen detector with the paired-bootstrap 95 % interval over tasks. Choose τ and
the step on the validation scenes only.
"""

from __future__ import annotations

import time

import numpy as np
import torch
import torch.nn.functional as F
from tqdm import tqdm

from interactron.checkpoint import detector_of
from interactron.data.features import build_cache
from interactron.data.store import Store
from interactron.evaluation import open_checkpoint, trajectory_rng
from interactron.experiments.flags import out_path, parser, setup
from interactron.experiments.results import gain_rows, gain_text, new_result, write_result
from interactron.experiments.scoring import Scorer
from interactron.experiments.views import depth_overlaps, frame0_marks, view_step
from interactron.methods.view_teacher import view_targets
from interactron.models.detr.box_ops import cxcywh_to_xyxy, pairwise_iou
from interactron.stats import Matches

TRAIN_STREAM = 77  # the training tasks' trajectories, apart from the evaluation's
CANDIDATE = 0.02  # frame-0 queries of the detection's class at least this confident
FEATURES = ("frame-0 score", "later score", "top query of the class", "rank in the class",
            "geometric overlap", "best geometric overlap", "queries overlapping",
            "embedding cosine", "size ratio", "frame-0 size", "margin to its best class",
            "overlap with the top query", "turns", "distance moved")  # candidates()' columns


def logit(p: torch.Tensor) -> torch.Tensor:
    return torch.logit(p.clamp(1e-4, 1 - 1e-4))


def candidates(probs: torch.Tensor, boxes: torch.Tensor, embed: torch.Tensor,
               poses: np.ndarray, sim, size: int, threshold: float
               ) -> tuple[torch.Tensor, list[tuple[int, int, int, int]]]:
    """Features (N, D) of every (later detection, frame-0 query) pair of one trajectory, and
    each pair's (frame k, later query, frame-0 query, class)."""
    xyxy = (cxcywh_to_xyxy(boxes) * size).double()
    area = ((xyxy[..., 2] - xyxy[..., 0]) * (xyxy[..., 3] - xyxy[..., 1])).clamp_min(1.0)
    emb = F.normalize(embed, dim=-1)
    top_other = logit(probs[0]).amax(1)  # (Q,) the frame-0 query's best class
    feats, index = [], []
    for k in range(1, len(probs)):
        dets_q, dets_c = torch.nonzero(probs[k] >= threshold, as_tuple=True)
        if not len(dets_q):
            continue
        overlaps = depth_overlaps(xyxy[0], xyxy[k], poses[0], poses[k], sim, size)  # (Q, Q, Z)
        rel = poses[k] - poses[0]
        turn = abs((rel[2] + 180.0) % 360.0 - 180.0) / 30.0
        shift = float(np.hypot(rel[0], rel[1]))
        for qk, c in zip(dets_q.tolist(), dets_c.tolist(), strict=True):
            cand = torch.nonzero(probs[0][:, c] >= CANDIDATE)[:, 0]
            if not len(cand):
                continue
            geo = overlaps[cand, qk].amax(1).float()
            p0 = probs[0][cand, c]
            best0 = int(probs[0][:, c].argmax())
            dup = pairwise_iou(xyxy[0][cand], xyxy[0][best0][None])[0][:, 0].float()
            f = torch.stack([
                logit(p0), logit(probs[k][qk, c]).expand(len(cand)),
                (cand == best0).float(), (p0[:, None] < p0[None]).sum(1).float() / len(p0),
                geo, (geo == geo.max()).float(), (geo >= 0.3).float().sum().expand(len(cand)),
                emb[0][cand] @ emb[k, qk],
                torch.log(area[k, qk] / area[0][cand]).float(), torch.log(area[0][cand]).float(),
                top_other[cand] - logit(p0), dup,
                torch.full((len(cand),), turn), torch.full((len(cand),), shift)], 1)
            assert f.shape[1] == len(FEATURES)
            feats.append(f)
            index += [(k, qk, int(q0), c) for q0 in cand.tolist()]
    return (torch.cat(feats) if feats else torch.zeros(0, len(FEATURES))), index


def labels_of(index: list[tuple[int, int, int, int]], boxes: torch.Tensor, task, states,
              size: int, n_classes: int) -> torch.Tensor:
    """1 where a pair's later detection is the stored instance whose frame-0 box the frame-0
    query overlaps best (IoU ≥ 0.5 both ways, same class)."""
    f0 = task.frame(states[0])
    if not len(f0.boxes):
        return torch.zeros(len(index))
    marks, _ = frame0_marks(boxes[0], f0.boxes.astype(np.float32) / size, f0.categories,
                            n_classes)
    owner = {}  # (frame-0 query, class) -> instance id
    for j, iid in enumerate(f0.instance_ids):
        nz = torch.nonzero(marks[j])
        if len(nz):
            owner[(int(nz[0, 0]), int(nz[0, 1]))] = int(iid)
    out = torch.zeros(len(index))
    cache_k: dict[int, tuple[torch.Tensor, np.ndarray, np.ndarray]] = {}
    for n, (k, qk, q0, c) in enumerate(index):
        if (q0, c) not in owner:
            continue
        if k not in cache_k:
            fk = task.frame(states[k])
            iou = (pairwise_iou(cxcywh_to_xyxy(boxes[k]) * size,
                                torch.as_tensor(fk.boxes, dtype=torch.float32))[0]
                   if len(fk.boxes) else torch.zeros(len(boxes[k]), 0))
            cache_k[k] = (iou, fk.categories, fk.instance_ids)
        iou, cats, ids = cache_k[k]
        same = [g for g in range(len(cats)) if cats[g] == c and iou[qk, g] >= 0.5]
        if same and int(ids[max(same, key=lambda g: float(iou[qk, g]))]) == owner[(q0, c)]:
            out[n] = 1.0
    return out


def trajectories(method, cache, store: Store, split: str, stream: int | None, limit: int,
                 with_labels: bool, desc: str):
    """Per task: frame-0 memory, frame-0 (logits, boxes), candidate features, index, labels and
    the view teacher's targets from frame 0 alone (its confident detections)."""
    theta = method.theta()
    size, a = store.image_size, method.cfg.adapt
    rows = []
    for task in tqdm(range(min(limit or cache.num_tasks, cache.num_tasks)), desc=desc):
        rng = (trajectory_rng(method.cfg.seed, task) if stream is None
               else trajectory_rng(method.cfg.seed, task, stream))
        states = method.rollout(cache, task, rng)
        frames = cache.gather([task], [states])
        with torch.no_grad():
            out = method.decode(theta, frames, per_task=False)
        probs, boxes, embed = (out[k][0] for k in ("logits", "boxes", "embed"))
        probs = probs.sigmoid()
        rec = store.task(split, task)
        feats, index = candidates(probs, boxes, embed, rec.poses[states], method.cfg.sim,
                                  size, a.view_threshold)
        lab = (labels_of(index, boxes, rec, states, size, probs.shape[-1]) if with_labels
               else None)
        rows.append({"frames": cache.gather([task], [states[:1]]), "logits": out["logits"][0, 0],
                     "boxes": boxes[0], "feats": feats, "index": index, "labels": lab,
                     "own": view_targets(out["logits"][0, :1], a.view_threshold, a.view_floor)})
    return rows


def fit(feats: torch.Tensor, labels: torch.Tensor, seed: int, epochs: int = 400
        ) -> torch.nn.Module:
    """A standardised 2-layer MLP of the pair features, trained with BCE (full batch, Adam)."""
    torch.manual_seed(seed)
    mean, std = feats.mean(0), feats.std(0).clamp_min(1e-6)
    net = torch.nn.Sequential(torch.nn.Linear(feats.shape[1], 32), torch.nn.ReLU(),
                              torch.nn.Linear(32, 1))
    opt = torch.optim.Adam(net.parameters(), lr=1e-2)
    x = (feats - mean) / std
    for _ in range(epochs):
        opt.zero_grad()
        F.binary_cross_entropy_with_logits(net(x)[:, 0], labels).backward()
        opt.step()
    net.mean, net.std = mean, std
    return net.eval()


def main() -> None:
    ap = parser("view_association", __doc__, "store", "detector", "tasks", "resamples", "out",
                "threads")
    ap.add_argument("--train-store", default="data/cpu")
    ap.add_argument("--train-tasks", type=int, default=1000)
    ap.add_argument("--taus", default="0.5,0.7,0.9")
    ap.add_argument("--lrs", default="0.001,0.003")
    args = setup(ap.parse_args())
    t0 = time.perf_counter()
    method, store, cache = open_checkpoint(args.detector, args.store, "test", "view-teacher",
                                           other_scenes=True)
    method.eval()
    train_store = Store(args.train_store)
    train_cache = build_cache(method.detector, detector_of(args.detector), train_store, "train",
                              method.cfg.train.feature_dtype)
    train = trajectories(method, train_cache, train_store, "train", TRAIN_STREAM,
                         args.train_tasks, True, "training pairs")
    x = torch.cat([r["feats"] for r in train])
    y = torch.cat([r["labels"] for r in train])
    net = fit(x, y, method.cfg.seed)
    with torch.no_grad():
        acc = ((net((x - net.mean) / net.std)[:, 0] > 0).float() == y).float().mean()
    print(f"training: {len(train)} tasks, {len(y)} pairs, {int(y.sum())} the same object; "
          f"train accuracy {acc:.3f}")
    evals = trajectories(method, cache, store, "test", None, args.tasks, True, "evaluation")
    scorer = Scorer(store, resamples=args.resamples)

    def matches(lg: torch.Tensor, bx: torch.Tensor) -> Matches:
        return scorer.outputs(method.detector, lg, bx)

    logits = torch.stack([r["logits"] for r in evals])
    boxes = torch.stack([r["boxes"] for r in evals])
    frozen = matches(logits, boxes)
    theta = {k: v.detach() for k, v in method.theta().items()}
    a = method.cfg.adapt
    result = new_result("view_association", [args.store, args.train_store, args.detector],
                        method.cfg.to_dict(), train_pairs=len(y))
    ex = torch.cat([r["feats"] for r in evals])
    ey = torch.cat([r["labels"] for r in evals])
    with torch.no_grad():
        prob = torch.sigmoid(net((ex - net.mean) / net.std)[:, 0])
    print(f"{args.store}: {len(evals)} tasks, {len(ey)} pairs, {int(ey.sum())} the same object")
    for tau in (float(t) for t in args.taus.split(",")):
        marks, at = [], 0
        true_marks = false_marks = 0
        for r in evals:
            mk = torch.zeros_like(r["logits"])
            n = len(r["index"])
            p, lab = prob[at:at + n], ey[at:at + n]
            at += n
            best: dict[tuple[int, int], tuple[float, int]] = {}
            for j, (k, qk, _, _) in enumerate(r["index"]):
                if p[j] >= tau and p[j] > best.get((k, qk), (-1.0, -1))[0]:
                    best[(k, qk)] = (float(p[j]), j)
            for _, j in best.values():
                _, _, q0, c = r["index"][j]
                mk[q0, c] = 1.0
                true_marks += int(lab[j])
                false_marks += 1 - int(lab[j])
            marks.append(mk)
        mk = torch.stack(marks)
        print(f"  tau {tau:g}: {int(mk.sum())} marks ({true_marks} pairs right, "
              f"{false_marks} wrong)")
        tried = [("rescore +2", matches(logits + 2 * mk, boxes))]
        for lr in (float(v) for v in args.lrs.split(",")):
            outs = []
            for i, r in enumerate(evals):
                own, weight = r["own"]  # frame 0's confident detections, as view_ceiling
                target = torch.maximum(own, mk[i])
                w = torch.maximum(weight, mk[i].amax(1)).clamp_min(a.view_background)
                outs.append(view_step(method, theta, r["frames"], target, w, lr))
            tried.append((f"step lr {lr:g}", matches(torch.stack([o[0] for o in outs]),
                                                     torch.stack([o[1] for o in outs]))))
        for use, m in tried:
            gain = scorer.gain(m, frozen)
            result.rows.extend(gain_rows(f"tau {tau:g}, {use}", store.root.name, gain, tau=tau,
                                         use=use, marks=int(mk.sum())))
            print(f"    {use:14s} {gain_text(gain)}", flush=True)
    print(f"{time.perf_counter() - t0:.0f} s")
    print(f"wrote {write_result(result, out_path(args, args.store))}")


if __name__ == "__main__":
    main()
