"""The multi-view code the view experiments share: where a frame-0 box stands in a later
view (through the two camera poses, at a grid of depths, optionally only near a depth read
by a sensor), frame-0 marks from the labels, from the instance ids or from the geometry
alone, and one SGD step of θ on the view teacher's loss towards such marks.

Boxes are cxcywh in [0, 1] unless named ``xyxy`` (pixels); ``probs`` and ``logits`` are
(frames, queries, classes) of one task's trajectory, frame 0 first.
"""

from __future__ import annotations

import numpy as np
import torch
import torch.nn.functional as F

from interactron.config import SimConfig, build
from interactron.models.detr.box_ops import cxcywh_to_xyxy, pairwise_iou
from interactron.options.inner import sgd_step
from interactron.sim import make_simulator
from interactron.sim.base import Pose
from interactron.sim.camera import floor_depth, project_boxes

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


def view_step(method, theta: dict[str, torch.Tensor], frames, target: torch.Tensor,
              weight: torch.Tensor, lr: float) -> tuple[torch.Tensor, torch.Tensor]:
    """Frame-0 (logits, boxes) of one task after one SGD step of θ on the view teacher's
    loss form (per-query class BCE towards ``target`` (Q, C), weighted by ``weight`` (Q,))."""
    p = {k: v.clone().requires_grad_() for k, v in theta.items()}
    logits = method.decode(p, frames, per_task=False)["logits"][0, 0]
    per_query = F.binary_cross_entropy_with_logits(logits, target, reduction="none")
    grads = torch.autograd.grad((per_query.sum(-1) * weight).sum(), list(p.values()))
    new = sgd_step(theta, dict(zip(theta, grads, strict=True)), lr)
    with torch.no_grad():
        out = method.decode(new, frames, per_task=False)
    return out["logits"][0, 0], out["boxes"][0, 0]
