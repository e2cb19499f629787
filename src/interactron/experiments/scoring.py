"""How every experiment scores frame 0: through the project's evaluator.

A :class:`Scorer` holds one store split's frame-0 ground truth. Detections become COCO
records with :func:`interactron.coco.to_coco_results` (task t is image t + 1, as the
evaluator numbers them), metrics come from :func:`interactron.coco.coco_metrics`, a
method on its own rollouts from :func:`interactron.evaluation.evaluate_method`, and gains from
:func:`interactron.stats.paired_bootstrap` over the same tasks.
"""

from __future__ import annotations

import json
from collections.abc import Callable
from typing import Any

import torch

from interactron.coco import coco_metrics, to_coco_results
from interactron.data.features import FeatureCache
from interactron.data.store import Store
from interactron.evaluation import evaluate_method
from interactron.frames import TaskFrames
from interactron.methods.base import Method, Params, first_frame, frame
from interactron.stats import Matches, paired_bootstrap

ThetaOf = Callable[[TaskFrames], tuple[Params, bool]]  # frames -> (θ, whether per task)


def task_results(detector: Any, outputs: dict[str, torch.Tensor], tasks: list[int]
                 ) -> list[dict[str, Any]]:
    """COCO records of frame-0 ``outputs`` (a leading task dimension) of ``tasks``."""
    return to_coco_results(detector.detections(outputs), [t + 1 for t in tasks])


class Scorer:
    """Frame-0 scoring of one split of a store (its tasks 0..N-1 as images 1..N)."""

    def __init__(self, store: Store, split: str = "test", resamples: int = 1000) -> None:
        self.store, self.split, self.resamples = store, split, resamples
        self.gt_path = store.coco_path(f"{split}_frame0")
        self.gt = json.loads(self.gt_path.read_text())

    def metrics(self, results: list[dict[str, Any]], tasks: int | None = None
                ) -> dict[str, Any]:
        """COCO metrics of ``results`` (the first ``tasks`` tasks only, when given), the
        results kept under ``results``."""
        ids = None if tasks is None else list(range(1, tasks + 1))
        return {**coco_metrics(self.gt_path, results, self.store.image_size, ids),
                "results": results}

    def matches(self, results: list[dict[str, Any]], tasks: int | None = None) -> Matches:
        """``results`` matched to the truth once, for paired bootstraps."""
        return Matches(self.gt, results, None if tasks is None else list(range(1, tasks + 1)))

    def outputs(self, detector: Any, logits: torch.Tensor, boxes: torch.Tensor) -> Matches:
        """Matches of every task's frame-0 (logits, boxes), each (T, Q, ·), tasks 0..T-1."""
        tasks = list(range(len(logits)))
        return self.matches(task_results(detector, {"logits": logits, "boxes": boxes}, tasks),
                            len(tasks))

    def gain(self, a: Matches | list[Matches], b: Matches | list[Matches]
             ) -> dict[str, dict[str, float]]:
        """Per metric: the gain of ``a`` over ``b`` and its paired-bootstrap interval."""
        return paired_bootstrap(a, b, self.resamples)

    def method(self, method: Method, cache: FeatureCache, seed: int, limit: int | None = None
               ) -> dict[str, Any]:
        """A method on its own rollouts (episodes of ``seed``), as ``interactron evaluate``
        scores it; the results kept."""
        return evaluate_method(method, cache, self.store, self.split, seed, limit=limit,
                               with_results=True)

    def thetas(self, method: Method, cache: FeatureCache,
               thetas_of: Callable[[TaskFrames], dict[str, tuple[Params, bool]]],
               batch: int = 16) -> dict[str, dict[str, Any]]:
        """Frame 0 of every task decoded with each θ that ``thetas_of`` names for a batch
        (one for all, or one per task): each one's metrics, in one pass over the cache so
        that work the θ share (a gradient of each batch) is done once."""
        results: dict[str, list[dict[str, Any]]] = {}
        for start in range(0, cache.num_tasks, batch):
            tasks = list(range(start, min(cache.num_tasks, start + batch)))
            frames = cache.gather(tasks, [[0]] * len(tasks))
            frames.tasks = tasks  # a θ may depend on the task (its other states, its walk)
            for name, (params, per_task) in thetas_of(frames).items():
                with torch.no_grad():
                    out = frame(method.decode(params, first_frame(frames), per_task=per_task),
                                0)
                results.setdefault(name, []).extend(task_results(method.detector, out, tasks))
        return {name: self.metrics(r) for name, r in results.items()}

    def theta(self, method: Method, cache: FeatureCache, theta_of: ThetaOf, batch: int = 16
              ) -> dict[str, Any]:
        """:meth:`thetas` of one θ."""
        return self.thetas(method, cache, lambda f: {"": theta_of(f)}, batch)[""]
