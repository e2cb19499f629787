"""A learned rescoring of frame 0 from the frozen detector's detections in the other views.

    python -m interactron.experiments view_fusion [--select data/cpu_val]
        [--report data/cpu_holdout,data/cpu]

The ``view_ceiling`` experiment finds that the frozen detector's own detections along a random
trajectory, mapped to frame 0 perfectly and used to rescore it, are worth +5.6 AP50 on the
validation scenes; a pairwise association (``view_association``) learned from the training
tasks ties the frozen detector. This probe learns the whole use end to end instead of the pairs
alone: a small transformer reads every query of every frame of the trajectory (its class
logits, box and the view's pose relative to frame 0; ``--embeddings`` adds its decoder
embedding), with an attention bias from each (frame-0 query, later query) pair's features
(``PAIR``: the geometry through the two camera poses among them), and outputs a correction of
frame 0's class logits. It is trained with the detector's focal loss towards the labels of the
frame it rescores (the best-overlapping query of each object, its class: the truth rescoring of
``view_ceiling``); the detector stays frozen. The training examples are rooted at any state of
a training task's tree, with views near it (``--anchors any``), or at frame 0 with random
trajectories (``--anchors frame0``).

The same network with the later views hidden (``frame 0 only``) measures how much of any gain
is plain recalibration of frame 0, which needs no views. The epoch is chosen on ``--select``
(the validation scenes) by AP50; the ``--report`` stores are scored once, at that epoch. Each
row is the AP50 gain over the frozen detector with the paired-bootstrap 95 % interval over
tasks, on the evaluation's own random trajectories (those the view teacher sees).
"""

from __future__ import annotations

import math
import time
from pathlib import Path

import numpy as np
import torch
import torch.nn.functional as F
from scipy.stats import rankdata
from torch import nn
from tqdm import tqdm

from interactron.checkpoint import detector_of
from interactron.data.features import build_cache
from interactron.data.store import Store
from interactron.evaluation import open_checkpoint, trajectory_rng
from interactron.experiments.flags import out_path, parser, setup
from interactron.experiments.results import gain_rows, gain_text, new_result, write_result
from interactron.experiments.scoring import Scorer
from interactron.experiments.views import depth_overlaps, frame0_marks, owners
from interactron.models.detr.box_ops import cxcywh_to_xyxy
from interactron.models.detr.criterion import sigmoid_focal_loss
from interactron.stats import paired_bootstrap

TRAIN_STREAM = 91  # the training tasks' trajectories, apart from the evaluation's
POSE = ("forward", "left", "sin turn", "cos turn")  # a view's pose in frame 0's camera
NEAR = (1.0, 120.0)  # a re-rooted example's views: at most this far (m) and turned (°)
PAIR = ("geometric overlap", "embedding cosine", "log size ratio", "class agreement")


def relative_pose(pose0: np.ndarray, pose: np.ndarray) -> list[float]:
    """A pose (x, y, yaw°) in the frame of ``pose0``: metres ahead, metres left, the turn."""
    yaw = math.radians(pose0[2])
    dx, dy = pose[0] - pose0[0], pose[1] - pose0[1]
    turn = math.radians(pose[2] - pose0[2])
    return [dx * math.cos(yaw) + dy * math.sin(yaw), -dx * math.sin(yaw) + dy * math.cos(yaw),
            math.sin(turn), math.cos(turn)]


def decoded(method, cache, task: int, states: list[int] | np.ndarray
            ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]:
    """The frozen detector's (logits, boxes, embeddings), each (F, Q, ·), on ``states``, and
    their encoder memory (F, L, d)."""
    frames = cache.gather([task], [list(states)])
    with torch.no_grad():
        out = method.decode(method.theta(), frames, per_task=False)
    return (*(out[k][0].float() for k in ("logits", "boxes", "embed")), frames.memory[0])


def box_appearance(memory: torch.Tensor, boxes: torch.Tensor) -> torch.Tensor:
    """(F, Q, d) unit mean encoder feature of the grid cells whose centres fall in each box
    (cxcywh, normalised; the nearest cell where none does): what the box looks like."""
    side = math.isqrt(memory.shape[1])
    centre = (torch.arange(side, dtype=torch.float32) + 0.5) / side
    cy, cx = torch.meshgrid(centre, centre, indexing="ij")  # row-major, as the memory
    cells = torch.stack([cx.reshape(-1), cy.reshape(-1)], -1)  # (L, 2)
    off = (cells[None, None] - boxes[..., None, :2]).abs()  # (F, Q, L, 2)
    inside = (off <= boxes[..., None, 2:] / 2).all(-1).float()
    nearest = F.one_hot((off ** 2).sum(-1).argmin(-1), len(cells)).float()
    weight = torch.where(inside.sum(-1, keepdim=True) > 0, inside, nearest)
    return F.normalize(weight @ memory.float() / weight.sum(-1, keepdim=True), dim=-1)


def inputs(logits: torch.Tensor, boxes: torch.Tensor, embed: torch.Tensor, poses: np.ndarray,
           sim, size: int, memory: torch.Tensor | None = None) -> dict[str, torch.Tensor]:
    """The network's inputs for frame 0 and its views (row 0 the frame to rescore): tokens
    (F, Q, D + C + 4 + len(POSE)), pair features (Q, (F-1)·Q, len(PAIR), one more with
    ``memory``: the boxes' appearance cosine), and frame 0's logits and boxes."""
    probs = logits.sigmoid()
    pose = torch.tensor([relative_pose(poses[0], p) for p in poses], dtype=torch.float32)
    tokens = torch.cat([embed, logits, boxes, pose[:, None].expand(-1, len(embed[0]), -1)], -1)
    xyxy = (cxcywh_to_xyxy(boxes) * size).double()
    area = ((xyxy[..., 2] - xyxy[..., 0]) * (xyxy[..., 3] - xyxy[..., 1])).clamp_min(1.0)
    emb = F.normalize(embed, dim=-1)
    pn = F.normalize(probs, dim=-1)
    look = box_appearance(memory, boxes) if memory is not None else None
    pairs = []
    for k in range(1, len(poses)):
        geo = depth_overlaps(xyxy[0], xyxy[k], poses[0], poses[k], sim, size).amax(-1).float()
        pair = [geo, emb[0] @ emb[k].T, torch.log(area[k][None] / area[0][:, None]).float(),
                pn[0] @ pn[k].T] + ([look[0] @ look[k].T] if look is not None else [])
        pairs.append(torch.stack(pair, -1))
    return {"tokens": tokens.half(), "pairs": torch.cat(pairs, 1).half(), "logits": logits[0],
            "boxes": boxes[0]}


def targets_of(rec, boxes0: torch.Tensor, size: int, n_classes: int, state: int = 0
               ) -> torch.Tensor:
    """(Q, C) 1 on each object's best-overlapping query (IoU ≥ 0.5) and class in ``state``."""
    truth_boxes, cats, *_ = rec.file.truth(state)
    marks, _ = frame0_marks(boxes0, np.asarray(truth_boxes, dtype=np.float32) / size,
                            np.asarray(cats), n_classes)
    return marks.amax(0) if len(marks) else torch.zeros(len(boxes0), n_classes)


def examples(method, store: Store, cache, split: str, streams: list[int | None], limit: int,
             desc: str, appearance: bool = False) -> list[dict[str, torch.Tensor]]:
    """One example a (task, trajectory stream): None is the evaluation's own trajectory."""
    size, rows = store.image_size, []
    n_tasks = min(limit or cache.num_tasks, cache.num_tasks)
    for task in tqdm(range(n_tasks), desc=desc):
        rec = store.task(split, task)
        for s in streams:
            rng = (trajectory_rng(method.cfg.seed, task) if s is None
                   else trajectory_rng(method.cfg.seed, task, s))
            states = method.rollout(cache, task, rng)
            logits, boxes, embed, memory = decoded(method, cache, task, states)
            ex = inputs(logits, boxes, embed, rec.poses[states], method.cfg.sim, size,
                        memory if appearance else None)
            ex["target"] = targets_of(rec, ex["boxes"], size, ex["logits"].shape[-1])
            ex["task"] = torch.tensor(task)
            rows.append(ex)
    return rows


def anchored_examples(method, store: Store, cache, split: str, per_task: int, n_views: int,
                      limit: int, seed: int, desc: str, appearance: bool = False
                      ) -> list[dict[str, torch.Tensor]]:
    """``per_task`` examples a task, each rooted at a random state of its tree instead of
    frame 0, with ``n_views`` other states near it (within ``NEAR`` metres and degrees) as its
    views: every state's labels train the network, not frame 0's alone."""
    size, rows = store.image_size, []
    rng = np.random.default_rng([seed, TRAIN_STREAM])
    for task in tqdm(range(min(limit or cache.num_tasks, cache.num_tasks)), desc=desc):
        rec = store.task(split, task)
        poses = rec.poses
        states = np.arange(len(poses))
        logits, boxes, embed, memory = decoded(method, cache, task, states)
        turn = np.abs((poses[:, None, 2] - poses[None, :, 2] + 180.0) % 360.0 - 180.0)
        near = ((np.hypot(*(poses[:, None, :2] - poses[None, :, :2]).transpose(2, 0, 1))
                 <= NEAR[0]) & (turn <= NEAR[1]) & ~np.eye(len(poses), dtype=bool))
        for anchor in rng.choice(states, size=min(per_task, len(states)), replace=False):
            pool = np.flatnonzero(near[anchor])
            if not len(pool):
                continue
            views = rng.choice(pool, size=n_views, replace=len(pool) < n_views)
            chosen = np.concatenate([[anchor], views])
            ex = inputs(logits[chosen], boxes[chosen], embed[chosen], poses[chosen],
                        method.cfg.sim, size, memory[chosen] if appearance else None)
            ex["target"] = targets_of(rec, ex["boxes"], size, logits.shape[-1], int(anchor))
            own0 = owners(rec, int(anchor), boxes[anchor], size, True)
            later = torch.cat([owners(rec, int(v), boxes[v], size, False) for v in views])
            ex["same"] = (own0[:, None] == later[None]) & (own0[:, None] >= 0)
            ex["task"] = torch.tensor(task)
            rows.append(ex)
    return rows


class Fusion(nn.Module):
    """Frame-0 queries attend to the later views' queries (and a null token), with a learned
    per-head bias from each pair's features, then to each other; the output is added to
    frame 0's logits (zero at the start, so the network starts at the frozen detector)."""

    def __init__(self, d_token: int, n_classes: int, skip: int = 0, assoc: bool = False,
                 n_pair: int = len(PAIR), width: int = 64, heads: int = 4, layers: int = 2,
                 dropout: float = 0.1) -> None:
        super().__init__()
        self.heads, self.layers, self.skip, self.assoc = heads, layers, skip, assoc
        d_token -= skip
        self.inp = nn.Sequential(nn.LayerNorm(d_token), nn.Linear(d_token, width))
        self.frame = nn.Embedding(2, width)  # frame 0 or a later view
        self.null = nn.Parameter(torch.zeros(1, 1, width))
        self.bias = nn.Sequential(nn.Linear(n_pair, 32), nn.ReLU(),
                                  nn.Linear(32, heads * layers + int(assoc)))
        self.cross = nn.ModuleList(nn.MultiheadAttention(width, heads, dropout, batch_first=True)
                                   for _ in range(layers))
        self.selfs = nn.ModuleList(nn.MultiheadAttention(width, heads, dropout, batch_first=True)
                                   for _ in range(layers))
        self.mlps = nn.ModuleList(nn.Sequential(nn.LayerNorm(width), nn.Linear(width, 4 * width),
                                                nn.GELU(), nn.Dropout(dropout),
                                                nn.Linear(4 * width, width))
                                  for _ in range(layers))
        self.norms = nn.ModuleList(nn.LayerNorm(width) for _ in range(2 * layers))
        self.out = nn.Linear(width, n_classes)
        nn.init.zeros_(self.out.weight), nn.init.zeros_(self.out.bias)

    def forward(self, tokens: torch.Tensor, pairs: torch.Tensor, views: bool = True
                ) -> torch.Tensor:
        """``tokens`` (B, F, Q, D), ``pairs`` (B, Q, (F-1)·Q, P) -> logit corrections (B, Q, C);
        ``views`` False hides every later view (only the null token is left to attend to).
        With ``assoc``, one more output of the pair network is added to every head's bias and
        kept in ``self.association`` (B, Q, (F-1)·Q): the logit that a pair is one object."""
        b, f, q, _ = tokens.shape
        frame = self.frame(torch.tensor([0] + [1] * (f - 1)))[None, :, None]
        x = self.inp(tokens[..., self.skip:]) + frame
        x0, later = x[:, 0], torch.cat([self.null.expand(b, -1, -1), x[:, 1:].flatten(1, 2)], 1)
        bias = self.bias(pairs).permute(0, 3, 1, 2)  # (B, H·layers [+1], Q, (F-1)·Q)
        if self.assoc:
            self.association = bias[:, -1]
            bias = bias[:, :-1] + bias[:, -1:]
        bias = F.pad(bias, (1, 0))  # the null token: no bias
        if not views:
            bias = bias.clone()
            bias[..., 1:] = -math.inf
        for i in range(self.layers):
            mask = bias[:, i * self.heads:(i + 1) * self.heads].reshape(b * self.heads, q, -1)
            h = self.norms[2 * i](x0)
            x0 = x0 + self.cross[i](h, later, later, attn_mask=mask, need_weights=False)[0]
            h = self.norms[2 * i + 1](x0)
            x0 = x0 + self.selfs[i](h, h, h, need_weights=False)[0]
            x0 = x0 + self.mlps[i](x0)
        return self.out(x0)


def candidate_mask(logits: torch.Tensor, floor: float) -> torch.Tensor:
    """1 on the (query, class) pairs the network may correct: frozen score ≥ ``floor``."""
    return (logits.sigmoid() >= floor).float()


def auc(same: np.ndarray, score: np.ndarray) -> float:
    """The chance that a random same-object pair scores above a random other pair."""
    r, n1 = rankdata(score), int(same.sum())
    return float((r[same].sum() - n1 * (n1 + 1) / 2) / (n1 * (len(same) - n1)))


def feature_auc(rows: list[dict[str, torch.Tensor]], n: int = 3000) -> dict[str, dict]:
    """How well each pair feature alone tells the same object (the instance ids) from another,
    over all pairs of the first ``n`` examples and over the geometric candidates only (overlap
    ≥ 0.3 at some depth), where the association is hard."""
    pairs = torch.cat([r["pairs"].float().reshape(-1, r["pairs"].shape[-1]) for r in rows[:n]])
    same = torch.cat([r["same"].reshape(-1) for r in rows[:n]]).numpy().astype(bool)
    names = (*PAIR, "appearance cosine")[:pairs.shape[1]]
    out = {}
    for part, keep in (("all pairs", np.ones(len(same), dtype=bool)),
                       ("geometric candidates", pairs[:, 0].numpy() >= 0.3)):
        out[part] = {"pairs": int(keep.sum()), "same": float(same[keep].mean()),
                     **{k: auc(same[keep], pairs[keep, i].numpy()) for i, k in enumerate(names)}}
        print(f"{part}: {int(keep.sum())} pairs, {same[keep].mean():.2%} the same object; AUC "
              + ", ".join(f"{k} {out[part][k]:.3f}" for k in names))
    return out


def stack(rows: list[dict[str, torch.Tensor]], key: str) -> torch.Tensor:
    return torch.stack([r[key] for r in rows]).float()


def corrected(net: Fusion, rows: list[dict[str, torch.Tensor]], views: bool, floor: float
              ) -> torch.Tensor:
    """Frame 0's logits after the network's correction, for every example (eval mode)."""
    net.eval()
    out = []
    with torch.no_grad():
        for i in range(0, len(rows), 64):
            lg = stack(rows[i:i + 64], "logits")
            delta = net(stack(rows[i:i + 64], "tokens"), stack(rows[i:i + 64], "pairs"), views)
            out.append(lg + delta * candidate_mask(lg, floor))
    return torch.cat(out)


def objective(scores: torch.Tensor, target: torch.Tensor, form: str, hard: int = 256
              ) -> torch.Tensor:
    """The training loss of a batch's (pair) logits: the detector's focal loss per marked
    object, or ``rank``: every marked pair against the batch's ``hard`` highest-scoring
    unmarked ones, the logistic loss of their difference (AP ranks pairs across images)."""
    if form == "focal":
        return sigmoid_focal_loss(scores, target, 0.25, 2.0) / target.sum().clamp_min(1.0)
    pos, neg = scores[target > 0], scores[target == 0]
    if not len(pos) or not len(neg):
        return scores.sum() * 0.0
    neg = neg.topk(min(hard, len(neg))).values
    return F.softplus(neg[None] - pos[:, None]).mean()


def train(train_rows: list[dict[str, torch.Tensor]], val_rows, score, views: bool, epochs: int,
          seed: int, skip: int, floor: float = 0.0, loss_form: str = "focal", assoc: float = 0.0,
          batch: int = 32, lr: float = 1e-3
          ) -> tuple[list[float], list[dict]]:
    """Fit a :class:`Fusion` (AdamW, one-cycle rate, :func:`objective` on the corrected
    logits), scoring ``score(logits)`` on the selection store after every epoch; returns the
    scores and the network's state after every epoch."""
    torch.manual_seed(seed)
    d_token, n_classes = train_rows[0]["tokens"].shape[-1], train_rows[0]["logits"].shape[-1]
    net = Fusion(d_token, n_classes, skip, assoc > 0, train_rows[0]["pairs"].shape[-1])
    opt = torch.optim.AdamW(net.parameters(), lr=lr, weight_decay=0.05)
    steps = epochs * math.ceil(len(train_rows) / batch)
    sched = torch.optim.lr_scheduler.OneCycleLR(opt, lr, total_steps=steps, pct_start=0.1)
    gen = torch.Generator().manual_seed(seed)
    curve, states = [], []
    for epoch in range(epochs):
        net.train()
        order, total = torch.randperm(len(train_rows), generator=gen), 0.0
        for i in range(0, len(order), batch):
            part = [train_rows[j] for j in order[i:i + batch].tolist()]
            lg = stack(part, "logits")
            keep = candidate_mask(lg, floor)
            lg = lg + net(stack(part, "tokens"), stack(part, "pairs"), views) * keep
            target = stack(part, "target")
            loss = objective(lg[keep.bool()], target[keep.bool()], loss_form)
            if assoc > 0 and views:  # the association's own loss, on the instance ids
                loss = loss + assoc * F.binary_cross_entropy_with_logits(
                    net.association, stack(part, "same"))
            opt.zero_grad()
            loss.backward()
            nn.utils.clip_grad_norm_(net.parameters(), 1.0)
            opt.step()
            sched.step()
            total += loss.detach().item() * len(part)
        ap50 = score(corrected(net, val_rows, views, floor))
        curve.append(ap50)
        states.append({k: v.clone() for k, v in net.state_dict().items()})
        print(f"  {'views' if views else 'frame 0 only'} epoch {epoch + 1}: train loss "
              f"{total / len(train_rows):.4f}, selection AP50 {ap50:.4f}", flush=True)
    return curve, states


def stores_of(spec: str) -> list[str]:
    """The stores of a comma list (empty items left out)."""
    return [s for s in spec.split(",") if s]


def main() -> None:
    ap = parser("view_fusion", __doc__, "detector", "tasks", "resamples", "out", "threads")
    ap.add_argument("--select", default="data/cpu_val", help="the store that picks the epoch")
    ap.add_argument("--report", default="data/cpu_holdout,data/cpu",
                    help="stores scored once at the chosen epoch (comma-separated)")
    ap.add_argument("--train-store", default="data/cpu")
    ap.add_argument("--train-tasks", type=int, default=1000)
    ap.add_argument("--train-split", default="train")
    ap.add_argument("--anchors", choices=("frame0", "any"), default="any",
                    help="root the training examples at frame 0 (with random trajectories) or "
                         "at any state of the tree (with views near it)")
    ap.add_argument("--trajectories", type=int, default=16,
                    help="examples a training task (random trajectories, or anchors)")
    ap.add_argument("--epochs", type=int, default=8)
    ap.add_argument("--floor", type=float, default=0.0,
                    help="correct (and train on) only the pairs whose frozen score is at least "
                         "this (0: every pair)")
    ap.add_argument("--loss", choices=("focal", "rank"), default="focal",
                    help="focal: the detector's loss towards the labels; rank: marked pairs "
                         "above the batch's hardest unmarked ones")
    ap.add_argument("--assoc", type=float, default=0.0,
                    help="weight of an auxiliary loss teaching one bias of the pair network "
                         "which pairs are one object (the training trees' instance ids; 0: "
                         "none)")
    ap.add_argument("--appearance", action="store_true",
                    help="one more pair feature: the cosine of the encoder features under the "
                         "two boxes")
    ap.add_argument("--embeddings", action="store_true",
                    help="give the network the decoder embeddings too (default: logits, boxes "
                         "and poses; the pairs' embedding cosine either way)")
    ap.add_argument("--fit-tasks", type=int, default=200,
                    help="also score the first N training tasks' frame 0 (how well the network "
                         "fits what it was trained on; 0: not)")
    ap.add_argument("--cache", type=Path, default=Path.home() / ".cache" / "interactron"
                    / "view_fusion_train.pt", help="the training examples, made once (rebuilt "
                                                  "when the options above change)")
    args = setup(ap.parse_args())
    if args.assoc and args.anchors == "frame0":
        ap.error("--assoc needs --anchors any (its labels are made with the re-rooted examples)")
    t0 = time.perf_counter()
    stores = {"select": (args.select, "test", args.tasks),
              **{s: (s, "test", args.tasks) for s in stores_of(args.report)}}
    if args.fit_tasks:
        stores["fit"] = (args.train_store, args.train_split, args.fit_tasks)
    opened = {}
    for name, (path, split, limit) in stores.items():
        method, store, cache = open_checkpoint(args.detector, path, split, "view-teacher",
                                               other_scenes=True)
        method.eval()
        opened[name] = (method, store, examples(method, store, cache, split, [None], limit,
                                                f"views of {path} ({split})", args.appearance),
                        split)
    method = opened["select"][0]
    key = (f"{args.train_store}:{args.train_split}:{args.anchors}:"
           f"{args.train_tasks}x{args.trajectories}" + (":same" if args.assoc else "")
           + (":look" if args.appearance else ""))
    saved = torch.load(args.cache) if args.cache.exists() else {}
    if saved.get("key") == key:
        train_rows = saved["rows"]
    else:
        train_store = Store(args.train_store)
        train_cache = build_cache(method.detector, detector_of(args.detector), train_store,
                                  args.train_split, method.cfg.train.feature_dtype)
        if args.anchors == "frame0":
            train_rows = examples(method, train_store, train_cache, args.train_split,
                                  [TRAIN_STREAM + r for r in range(args.trajectories)],
                                  args.train_tasks, "training trajectories", args.appearance)
        else:
            n_views = len(opened["select"][2][0]["tokens"]) - 1
            train_rows = anchored_examples(method, train_store, train_cache, args.train_split,
                                           args.trajectories, n_views, args.train_tasks,
                                           method.cfg.seed, "training anchors", args.appearance)
        args.cache.parent.mkdir(parents=True, exist_ok=True)
        torch.save({"key": key, "rows": train_rows}, args.cache)
    print(f"{len(train_rows)} training trajectories, "
          f"{int(sum(r['target'].sum() for r in train_rows))} frame-0 objects marked")
    scorers, frozen = {}, {}
    for name, (m, store, rows, split) in opened.items():
        boxes, scorer = stack(rows, "boxes"), Scorer(store, split)
        scorers[name] = (lambda lg, scorer=scorer, boxes=boxes, m=m:
                         scorer.outputs(m.detector, lg, boxes))
        frozen[name] = scorers[name](stack(rows, "logits"))
    select_rows = opened["select"][2]
    result = new_result("view_fusion", [args.select, *stores_of(args.report), args.train_store,
                                        args.detector], method.cfg.to_dict(),
                        train_trajectories=len(train_rows))
    if args.assoc:
        result.extra["feature_auc"] = feature_auc(train_rows)
    d_token, n_classes = train_rows[0]["tokens"].shape[-1], train_rows[0]["logits"].shape[-1]
    skip = 0 if args.embeddings else d_token - n_classes - 4 - len(POSE)
    for views in (True, False):
        curve, states = train(train_rows, select_rows,
                              lambda lg: float(scorers["select"](lg).ap()["AP50"][0]),
                              views, args.epochs, method.cfg.seed, skip, args.floor, args.loss,
                              args.assoc)
        best = int(np.argmax(curve))
        net = Fusion(d_token, n_classes, skip, args.assoc > 0, train_rows[0]["pairs"].shape[-1])
        net.load_state_dict(states[best])
        label = "views" if views else "frame 0 only"
        print(f"{label}: epoch {best + 1} chosen on {args.select}")
        for name, (_, _, rows, split) in opened.items():
            gain = paired_bootstrap(scorers[name](corrected(net, rows, views, args.floor)),
                                    frozen[name],
                                    args.resamples)
            where = f"{stores[name][0]} ({split})"
            result.rows.extend(gain_rows(label, where, gain, epoch=best + 1, curve=curve))
            print(f"  {where:25s} {gain_text(gain)}", flush=True)
    print(f"{time.perf_counter() - t0:.0f} s")
    print(f"wrote {write_result(result, out_path(args, args.select))}")


if __name__ == "__main__":
    main()
