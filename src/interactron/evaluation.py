"""The evaluation pipeline: the detections on frame 0 of every task, scored by
:mod:`interactron.coco` (and, beside it, by the authors' pooled metric,
:mod:`interactron.pooled_metric`), for a detector on images, a method on the feature cache, or a
checkpoint (opened with its store and feature cache, built where missing).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import torch

from interactron.checkpoint import (
    CheckpointError,
    article,
    detector_of,
    read_meta,
    require_finished,
)
from interactron.coco import coco_metrics, to_coco_results
from interactron.data.datasets import FirstFrames, collate
from interactron.data.features import FeatureCache, build_cache
from interactron.data.store import Store, StoreError
from interactron.methods import Method, load_method
from interactron.pooled_metric import pooled_metrics
from interactron.sim import scene_ids


@torch.no_grad()
def evaluate_single_frame(detector: torch.nn.Module, store: Store, split: str = "test",
                          batch_size: int = 32) -> dict[str, Any]:
    """COCO metrics of the (frozen) detector on frame 0 of every task of ``split``."""
    was_training = detector.training
    detector.eval()
    loader = torch.utils.data.DataLoader(FirstFrames(store, split), batch_size=batch_size,
                                         collate_fn=collate)
    results = []
    for images, _, ids in loader:
        dets = detector.detections(detector(detector.preprocess(images)))
        results += to_coco_results(dets, ids)
    detector.train(was_training)
    gt = store.coco_path(f"{split}_frame0")
    return {**coco_metrics(gt, results, store.image_size),
            **pooled_metrics(gt, results, store.image_size)}


EVAL_STREAM = 1_000_003  # keeps evaluation trajectories apart from training ones


def trajectory_rng(seed: int, task: int, stream: int = EVAL_STREAM) -> np.random.Generator:
    """The random generator of one task's trajectory: a function of (seed, stream, task)."""
    return np.random.default_rng([seed, stream, task])


def evaluate_method(method: Method, cache: FeatureCache, store: Store, split: str, seed: int,
                    batch_size: int = 16, progress: bool = False, limit: int | None = None,
                    with_results: bool = False) -> dict[str, Any]:
    """COCO metrics of ``method`` on frame 0 of every task of ``split`` (the first ``limit``
    tasks if given), frames from ``cache``; ``with_results``: also the detections themselves
    (COCO result records, under ``results``), for paired comparisons over tasks.

    Each task's trajectory follows the method's policy in the stored action tree (random
    policies draw from :func:`trajectory_rng`, so a seed gives the same episodes every time).
    """
    from tqdm import tqdm

    was_training = method.training
    method.eval()
    results = []
    n = cache.num_tasks if limit is None else min(limit, cache.num_tasks)
    for start in tqdm(range(0, n, batch_size), desc=f"evaluate {split}", disable=not progress):
        tasks = list(range(start, min(n, start + batch_size)))
        with torch.no_grad():
            states = [method.rollout(cache, t, trajectory_rng(seed, t)) for t in tasks]
        frames = cache.gather(tasks, states).to(method.device)
        with torch.no_grad():
            dets = method.detector.detections(method.predict(frames))
        results += to_coco_results(dets, [t + 1 for t in tasks])
    method.train(was_training)
    gt = store.coco_path(f"{split}_frame0")
    ids = None if limit is None else list(range(1, n + 1))
    metrics = {**coco_metrics(gt, results, store.image_size, ids),
               **pooled_metrics(gt, results, store.image_size, ids)}
    return {**metrics, "results": results} if with_results else metrics


def open_checkpoint(checkpoint: str | Path, store: str | Path | Store | None = None,
                    split: str = "test", as_method: str | None = None,
                    values: dict[str, dict[str, Any]] | None = None, dtype: str | None = None,
                    progress: bool = False, other_scenes: bool = False,
                    allow_unfinished: bool = False) -> tuple[Method, Store, FeatureCache]:
    """A checkpoint's method (or the test-time baseline ``as_method`` around it; ``values``:
    values of the test-time sections, ``adapt`` and ``options``, instead of the checkpoint's),
    the store to evaluate it on (default: its config's; its test tasks and tree depth must be
    the checkpoint's) and the feature cache of ``split`` (built if missing, where
    :func:`~interactron.data.features.cache_root` says); ``other_scenes``: the store's tasks
    may be others (validation or held-out scenes) as long as its frames, trees and categories
    are what the checkpoint was trained on. The checkpoint of an unfinished run is refused
    unless ``allow_unfinished``."""
    require_finished(checkpoint, allow_unfinished)
    model = load_method(checkpoint, as_method, values)
    if not model.cfg.adapt.at_test and not model.learns_loss:
        raise CheckpointError(f"no train at test (--no-adapt) needs an Interactron model; "
                              f"{checkpoint} holds {article(model.name)} model")
    if store is None and not Path(model.cfg.store).exists():
        raise StoreError(f"no store at {model.cfg.store} (the checkpoint config's); pass "
                         f"--store, e.g. {model.cfg.store}-test from `interactron collect "
                         "--test-only` (its test tasks alone)")
    st = store if isinstance(store, Store) else Store(store or model.cfg.store)
    if st.image_size != model.detector.image_size:
        raise StoreError(f"store {st.root} has {st.image_size} px frames but the checkpoint "
                         f"was trained at {model.detector.image_size} px; evaluate on a "
                         "matching store")
    if other_scenes:
        st.check_compatible(model.cfg.to_dict(), "the checkpoint's")
        own = sorted(set(st.test_scenes()) & set(scene_ids(model.cfg.sim, "test")))
        if own:
            raise StoreError(f"--other-scenes: store {st.root} holds tasks in the checkpoint's "
                             f"own test scenes ({own[0]}..{own[-1]}); drop --other-scenes to "
                             "score its test split, or pass a store of other scenes (e.g. "
                             "`interactron collect -c configs/cpu_val.yaml`)")
    else:
        st.check_test_tasks(model.cfg.to_dict(), "the checkpoint's")
    cache = build_cache(model.detector, detector_of(checkpoint), st, split,
                        dtype or model.cfg.train.feature_dtype, progress=progress)
    meta = read_meta(checkpoint)
    frames = meta.get("frames", 1)  # a trained method's: its supervisor's frame count
    if "method" in meta and model.moves and frames != cache.depth + 1:
        raise StoreError(f"store {st.root} holds trees of depth {cache.depth} ({cache.depth + 1}"
                         f" frames a task) but {checkpoint} takes {frames} frames; evaluate on "
                         f"a store collected with collect.depth={frames - 1}")
    return model, st, cache


def evaluate_checkpoint(checkpoint: str | Path, store: str | Path | Store | None = None,
                        seed: int | None = None, as_method: str | None = None,
                        values: dict[str, dict[str, Any]] | None = None,
                        dtype: str | None = None, progress: bool = False,
                        other_scenes: bool = False, with_results: bool = False
                        ) -> dict[str, Any]:
    """Test metrics of a checkpoint (see :func:`open_checkpoint` and
    :func:`evaluate_method`); the seed of the random policies' episodes defaults to the
    checkpoint's."""
    model, st, cache = open_checkpoint(checkpoint, store, "test", as_method, values, dtype,
                                       progress, other_scenes)
    return evaluate_method(model, cache, st, "test", model.cfg.seed if seed is None else seed,
                           progress=progress, with_results=with_results)
