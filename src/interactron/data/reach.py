"""Reach, from the labels: which of the detector's frame-0 misses a trajectory of the action
tree reaches.

A frame-0 object is *missed* when the detector has no same-class detection of it with IoU ≥ 0.5
and score ≥ 0.3; a trajectory *reaches* it when a later frame shows it at least 1.5× larger
(visible pixels) than frame 0 does, or the detector finds it there. It reads the labels of
every state of the tree, so it is privileged, training-time information, like IFGA (frame 0's
labels). The policy-reach experiments score policies with it; ``options.trajectory_cost:
reach`` (:mod:`interactron.options.reach`) makes it the cost the learned policy imitates.
"""

from __future__ import annotations

import itertools
from typing import Any

import numpy as np
import torch

from interactron.data.features import FeatureCache
from interactron.data.store import Store
from interactron.models.detr.box_ops import pairwise_iou
from interactron.models.detr.detector import Detector

SCORE, IOU, LARGER = 0.3, 0.5, 1.5


def detected(det: dict[str, np.ndarray], boxes: np.ndarray, cats: np.ndarray) -> np.ndarray:
    """Whether each truth box (xyxy) has a same-class detection (IoU ≥ 0.5, score ≥ 0.3)."""
    keep = det["scores"] >= SCORE
    dboxes, dlabels = det["boxes"][keep], det["labels"][keep]
    if not len(boxes) or not len(dboxes):
        return np.zeros(len(boxes), dtype=bool)
    iou = pairwise_iou(*(torch.as_tensor(x, dtype=torch.float64) for x in (boxes, dboxes)))[0]
    ok = (iou.numpy() >= IOU) & (cats[:, None] == dlabels[None])
    return ok.any(1)


def task_table(store: Store, split: str, cache: FeatureCache, detector: Detector, task: int,
               keep_outputs: bool = False) -> dict[str, Any]:
    """One task: its frame-0 objects, which ``detector`` misses, and per state (S, objects)
    whether each is seen 1.5× larger, detected, and reached (larger or detected);
    ``keep_outputs``: also the detector's outputs on every state (``"outputs"``: logits and
    boxes, (S, Q, ·)), for a caller that needs them too."""
    rec = store.task(split, task)
    n = rec.num_states
    frames = cache.gather([task], [list(range(n))])
    with torch.no_grad():
        memory = {"memory": frames.memory[0], "pos": detector.pos.expand(n, -1, -1)}
        if frames.ref is not None:
            memory["ref"] = frames.ref[0]
        out = detector.head(memory)
        dets = [{k: v.numpy() for k, v in d.items()} for d in detector.detections(out)]
    boxes0, cats0, ids0, areas0 = (np.asarray(x) for x in rec.file.truth(0))
    missed = ~detected(dets[0], boxes0.astype(float), cats0)
    larger = np.zeros((n, len(ids0)), dtype=bool)
    found = np.zeros((n, len(ids0)), dtype=bool)
    for s in range(n):
        b, c, ids, areas = (np.asarray(x) for x in rec.file.truth(s))
        pos = {int(i): k for k, i in enumerate(ids)}
        hit = detected(dets[s], b.astype(float), c)
        for j, i in enumerate(ids0):
            k = pos.get(int(i))
            if k is not None:
                larger[s, j] = areas[k] >= LARGER * max(float(areas0[j]), 1.0)
                found[s, j] = hit[k]
    table = {"missed": missed, "larger": larger, "found": found, "reached": larger | found,
             "transitions": cache.tree(task)}
    if keep_outputs:
        table["outputs"] = out
    return table


def reach(table: dict[str, Any], states: list[int]) -> tuple[np.ndarray, np.ndarray]:
    """Per frame-0 object: (reached, seen larger) along ``states`` (frame 0 excluded)."""
    later = states[1:]
    return table["reached"][later].any(0), table["larger"][later].any(0)


def trajectory_states(transitions: np.ndarray, depth: int, n_actions: int = 4) -> np.ndarray:
    """(A^depth, depth): the states after frame 0 of every trajectory, base-A order."""
    actions = np.array(list(itertools.product(range(n_actions), repeat=depth)))  # (T, depth)
    state, later = np.zeros(len(actions), dtype=np.int64), []
    for step in range(depth):  # every trajectory at once: follow() over the whole table
        state = transitions[state, actions[:, step]]
        later.append(state)
    return np.stack(later, 1)


def trajectory_counts(table: dict[str, Any], depth: int, n_actions: int = 4) -> np.ndarray:
    """(A^depth, 2): misses reached and objects seen larger by each trajectory, base-A order
    (the row of actions (a₁, …, aₙ) is Σ aᵢ A^(n−i), as the policy's cost table has it)."""
    states = trajectory_states(table["transitions"], depth, n_actions)
    reached = table["reached"][states].any(1)  # (T, objects)
    larger = table["larger"][states].any(1)
    return np.stack([reached[:, table["missed"]].sum(1), larger.sum(1)], 1).astype(np.int64)
