"""The cost of ``options.trajectory_cost: reach``: minus the detector's frame-0 misses each
trajectory of the action tree reaches (:mod:`interactron.data.reach`, from the trees' labels),
for every (task, trajectory) at once, kept beside the feature cache. The reach hook
(:class:`interactron.options.trajectory.Reach`) fills the policy's cost table with it before
training (a named option; the paper: IFGA).
"""

from __future__ import annotations

import contextlib
import hashlib
import io
import json
from pathlib import Path

import numpy as np
import torch
from tqdm import tqdm

from interactron.atomic import write_bytes
from interactron.checkpoint import weights_digest
from interactron.data.features import FeatureCache
from interactron.data.reach import IOU, LARGER, SCORE, task_table, trajectory_counts
from interactron.data.store import Store
from interactron.models.detr.detector import Detector

SEEN_WEIGHT = 1e-3  # in the cost: each object seen larger counts this much of a reached miss
COSTS_VERSION = 1  # in the kept table's name: raise it when what a trajectory reaches changes


def costs_path(cache: FeatureCache, detector: Detector) -> Path:
    """Where :func:`reach_costs` keeps its table: beside the feature cache (whose directory is
    keyed by the detector's and the store's content), named by the detector's own weights,
    the thresholds of reach and ``COSTS_VERSION``, so a change to any computes it afresh."""
    key = json.dumps({"version": COSTS_VERSION, "score": SCORE, "iou": IOU, "larger": LARGER,
                      "seen_weight": SEEN_WEIGHT,
                      "detector": weights_digest(detector.state_dict())})
    return cache.dir / f"reach-costs-{hashlib.sha256(key.encode()).hexdigest()[:16]}.npy"


def reach_costs(store: Store, split: str, cache: FeatureCache, detector: Detector,
                progress: bool = False, reuse: bool = True) -> torch.Tensor:
    """(tasks, A^depth) cost of every trajectory of every task: minus the misses it reaches,
    minus ``SEEN_WEIGHT`` × the objects it shows larger (lowest = best, as IFGA).
    ``reuse``: read the table :func:`costs_path` kept, and keep a new one there (it does not
    depend on the seed, so each seed of a run after the first skips computing it)."""
    n_actions = cache.transitions.shape[1]  # the tree's actions
    path, shape = costs_path(cache, detector), (cache.num_tasks, n_actions ** cache.depth)
    if reuse and path.is_file():
        try:
            kept = np.load(path, allow_pickle=False)
        except (OSError, ValueError):  # damaged: computed again below, and replaced
            kept = None
        if kept is not None and kept.shape == shape and kept.dtype == np.float64:
            return torch.from_numpy(kept)
    rows, was_training = [], detector.training
    detector.eval()  # its detections as at test time (no dropout)
    for task in tqdm(range(cache.num_tasks), desc=f"reach of every {split} trajectory",
                     disable=not progress):
        counts = trajectory_counts(task_table(store, split, cache, detector, task), cache.depth,
                                  n_actions)
        rows.append(-(counts[:, 0] + SEEN_WEIGHT * counts[:, 1]))
    detector.train(was_training)
    table = np.stack(rows).astype(np.float64)
    if reuse:
        buffer = io.BytesIO()
        np.save(buffer, table, allow_pickle=False)
        with contextlib.suppress(OSError):  # a read-only cache: computed again next time
            write_bytes(path, buffer.getvalue())
    return torch.from_numpy(table)
