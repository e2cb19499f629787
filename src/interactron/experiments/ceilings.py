"""Headroom: what adaptation could gain at most on a store's tasks, beside what methods get.

Each ceiling reads labels a method never sees, so none is a method:

- **oracle step**: θ stepped along the *true* frame-0 gradient ∇θ L_det(θ, f₀) of the task
  being scored (its own labels), at the test-time step size α;
- **fine-tuned θ**: θ trained on the training tasks' frame 0 with L_det and no adaptation
  (how much of a gain is only training on task data);
- **perfect explorer**: a trained method on each task's trajectory that reaches the most of
  the frozen detector's misses (:mod:`interactron.data.reach`);
- **policy reach**: the share of those misses that random trajectories, the best trajectory
  and a learned policy reach.

``interactron reproduce --ablations headroom`` puts them in its report; the experiments
``headroom`` and ``policy_reach`` (``python -m interactron.experiments NAME``) sweep the same
measures more widely.
"""

from __future__ import annotations

import itertools
from collections.abc import Callable
from typing import Any

import numpy as np
import torch
from tqdm import tqdm

from interactron.data.datasets import batch_indices
from interactron.data.features import FeatureCache
from interactron.data.reach import reach, task_table, trajectory_counts
from interactron.data.store import Store
from interactron.data.tree import follow
from interactron.evaluation import trajectory_rng
from interactron.experiments.gradients import detection_gradients
from interactron.experiments.scoring import Scorer, ThetaOf
from interactron.frames import TaskFrames
from interactron.methods.base import Method, Params, frame
from interactron.options.inner import sgd_step


def true_gradients(method: Method, params: Params, frames: TaskFrames) -> Params:
    """∇θ L_det(θᵢ, f₀) of every task, each against its own boxes, at per-task ``params``
    (a leading task dimension)."""
    return detection_gradients(method, frames, params=params)


def oracle_theta(method: Method, alpha: float, steps: int = 1) -> ThetaOf:
    """θ after ``steps`` steps of size ``alpha`` along each task's true frame-0 gradient."""
    theta = {k: v.detach() for k, v in method.theta().items()}

    def stepped(frames: TaskFrames) -> tuple[Params, bool]:
        p = {k: v.expand(len(frames.targets), *v.shape) for k, v in theta.items()}
        for _ in range(steps):
            g = true_gradients(method, p, frames)
            p = sgd_step(p, g, alpha)
        return p, True

    return stepped


STEP_ALPHAS = (1e-3, 3e-3, 0.01, 0.03, 0.1)  # the grid a ceiling's step size is chosen from


def random_walk(tree: Any, depth: int, rng: np.random.Generator, n_actions: int = 4
                ) -> list[int]:
    """States (frame 0 first) of a uniform random trajectory of ``depth`` actions in a task's
    transition table: the draws P_rand makes (``SupervisorMethod.next_action``)."""
    states = [0]
    for _ in range(depth):
        states.append(int(tree[states[-1], int(rng.integers(0, n_actions))]))
    return states


def later_frames_gradients(method: Method, later: TaskFrames, params: Params) -> Params:
    """∇θ Σ_f L_det(θ, f) over one task's later frames ``later`` (1 task × F' frames, each
    frame's loss against its own boxes), at ``params`` (no task dimension)."""
    with torch.enable_grad():
        theta = {k: v.detach().clone().requires_grad_() for k, v in params.items()}
        out = method.decode(theta, later, per_task=False)
        loss = sum(method.detection_loss(frame(out, f), [t])
                   for f, t in enumerate(later.targets[0]))
        grads = torch.autograd.grad(loss, list(theta.values()), allow_unused=True)
    return {k: torch.zeros_like(v) if g is None else g
            for (k, v), g in zip(theta.items(), grads, strict=True)}


def premise_theta(method: Method, cache: FeatureCache, alpha: float, steps: int, seed: int
                  ) -> ThetaOf:
    """(P), the paper's premise with perfect supervision: θ after ``steps`` SGD steps of size
    ``alpha`` along the true detection-loss gradient of each task's *later* frames only, those
    of a random trajectory (episodes of ``seed``) with their own labels. A later frame that is
    frame 0's state again (a blocked move, or a walk back) is left out, so no frame-0 label
    is read; a task whose walk never leaves frame 0 keeps θ."""
    theta = {k: v.detach() for k, v in method.theta().items()}

    def stepped(frames: TaskFrames) -> tuple[Params, bool]:
        if frames.tasks is None:
            raise ValueError("premise_theta needs the tasks of the frames (Scorer sets them)")
        per_task = []
        for t in frames.tasks:
            later = [s for s in random_walk(cache.tree(t), cache.depth, trajectory_rng(seed, t))
                     if s != 0]
            p = theta
            if later:
                seen = cache.gather([t], [later])
                for _ in range(steps):
                    p = sgd_step(p, later_frames_gradients(method, seen, p), alpha)
            per_task.append(p)
        return {k: torch.stack([p[k] for p in per_task]) for k in theta}, True

    return stepped


def choose_premise_alphas(detector: Method, store: Store, cache: FeatureCache, seed: int
                          ) -> dict[int, float]:
    """(P)'s step size for 1 and 3 steps: the α of :data:`STEP_ALPHAS` with the best
    frame-0 AP50 on ``store``'s tasks (the validation scenes)."""
    scorer, chosen = Scorer(store), {}
    for steps in (1, 3):
        ap50 = {a: scorer.theta(detector, cache, premise_theta(detector, cache, a, steps,
                                                               seed))["AP50"]
                for a in STEP_ALPHAS}
        chosen[steps] = max(ap50, key=ap50.get)
    return chosen


def finetune_theta(method: Method, train_cache: FeatureCache, epochs: int, lr: float,
                   batch: int, clip: float, seed: int, any_state: bool = False,
                   progress: bool = False,
                   each_epoch: Callable[[int, Params], None] | None = None) -> Params:
    """θ trained on the training tasks' frame 0 (``any_state``: a random stored state of
    each task instead) with L_det: Adam, linearly decayed from ``lr``, gradient norm clipped
    at ``clip``, batches and states drawn from ``seed``; ``each_epoch(epoch, θ)`` is called
    after every epoch."""
    params = {k: v.detach().clone().requires_grad_() for k, v in method.theta().items()}
    opt = torch.optim.Adam(params.values(), lr=lr)
    n = train_cache.num_tasks
    per_epoch, steps = max(1, n // batch), max(1, epochs * n // batch)
    rng = np.random.default_rng(seed)
    for step in tqdm(range(steps), desc="fine-tune θ on frame 0", disable=not progress):
        tasks = batch_indices(step, batch, n, seed)
        pick = [[int(rng.integers(len(train_cache.tree(k))))] if any_state else [0]
                for k in tasks]
        frames = train_cache.gather(tasks, pick)
        for g in opt.param_groups:
            g["lr"] = lr * (1 - step / steps)
        out = frame(method.decode(params, frames, per_task=False), 0)
        loss = method.detection_loss(out, [t[0] for t in frames.targets])
        opt.zero_grad()
        loss.backward()
        torch.nn.utils.clip_grad_norm_(params.values(), clip)
        opt.step()
        if each_epoch is not None and (step + 1) % per_epoch == 0:
            each_epoch((step + 1) // per_epoch, {k: v.detach() for k, v in params.items()})
    return {k: v.detach() for k, v in params.items()}


def reach_tables(store: Store, cache: FeatureCache, detector: Any, progress: bool = False
                 ) -> list[dict[str, Any]]:
    """Per task of the test split: :func:`~interactron.data.reach.task_table` (which
    frame-0 objects the detector misses, which each state reaches)."""
    was_training = detector.training
    detector.eval()
    tables = [task_table(store, "test", cache, detector, t)
              for t in tqdm(range(cache.num_tasks), desc="reach of every state",
                            disable=not progress)]
    detector.train(was_training)
    return tables


def most_reaching(tables: list[dict[str, Any]], depth: int, n_actions: int = 4
                  ) -> list[list[int]]:
    """Each task's states along its trajectory that reaches the most misses (ties: the most
    objects seen larger, then the first in base-A order)."""
    every = list(itertools.product(range(n_actions), repeat=depth))
    chosen = []
    for t in tables:
        key = trajectory_counts(t, depth, n_actions) @ np.array([1000, 1])
        chosen.append(follow(t["transitions"], list(every[int(key.argmax())])))
    return chosen


def reach_interval(gain: np.ndarray, missed: np.ndarray, resamples: int = 2000,
                   seed: int = 0) -> tuple[float, float]:
    """95 % interval of Σ gain / Σ missed over task resamples (a policy's reach over
    random's exact mean, as a share of the misses)."""
    rng = np.random.default_rng(seed)
    draws = rng.integers(0, len(gain), (resamples, len(gain)))
    ratios = gain[draws].sum(1) / np.maximum(missed[draws].sum(1), 1)
    return float(np.percentile(ratios, 2.5)), float(np.percentile(ratios, 97.5))


def policy_reach(tables: list[dict[str, Any]], depth: int,
                 policies: dict[str, list[list[int]]]) -> dict[str, Any]:
    """Shares of the misses reached (and of all frame-0 objects seen 1.5× larger) by random
    trajectories (the exact mean over all of each task's), each task's best one, and each
    of ``policies`` (name -> every task's states), with its interval over random."""
    counts = [trajectory_counts(t, depth) for t in tables]  # (A^n, 2) a task
    missed = np.array([t["missed"].sum() for t in tables], dtype=float)
    objects = sum(len(t["missed"]) for t in tables)
    n_missed = max(missed.sum(), 1.0)
    random_mean = np.array([c[:, 0].mean() for c in counts])
    rows = [{"policy": "random (exact mean over every trajectory)",
             "missed_reached": random_mean.sum() / n_missed,
             "seen_larger": sum(c[:, 1].mean() for c in counts) / objects},
            {"policy": "the best trajectory of each task (a perfect explorer)",
             "missed_reached": sum(c[:, 0].max() for c in counts) / n_missed,
             "seen_larger": sum(c[:, 1].max() for c in counts) / objects}]
    for name, states in policies.items():
        got = np.zeros(len(tables))
        larger = 0
        for k, (t, s) in enumerate(zip(tables, states, strict=True)):
            r_m, r_l = reach(t, s)
            got[k] = r_m[t["missed"]].sum()
            larger += int(r_l.sum())
        lo, hi = reach_interval(got - random_mean, missed)
        rows.append({"policy": name, "missed_reached": got.sum() / n_missed,
                     "seen_larger": larger / objects,
                     "over_random": {"gain": (got - random_mean).sum() / n_missed, "lo": lo,
                                     "hi": hi}})
    return {"objects": objects, "missed": int(missed.sum()), "rows": rows}


def measure(detector: Method, store: Store, cache: FeatureCache, alpha: float,
            runs: dict[str, tuple[Method, FeatureCache]], finetuned: Params | None,
            seed: int, progress: bool = False,
            premise_alphas: dict[int, float] | None = None) -> dict[str, Any]:
    """Every ceiling on the test tasks of ``store``: rows (each its name under ``row`` and its
    metrics with their results, in order) and policy reach. ``detector``: the frozen detector
    as a single-frame method (its θ is the one stepped); ``runs``: trained methods, each with
    its own cache of the store, scored after a perfect explorer (an Interactron's policy's
    reach is reported); ``finetuned``: θ from :func:`finetune_theta` (None: that row is left
    out); ``seed``: of the methods' random episodes (and of (P)'s walks); ``premise_alphas``:
    (P)'s step size for 1 and 3 steps, chosen on the validation scenes
    (:func:`choose_premise_alphas`; None: no (P) rows)."""
    rows: dict[str, dict[str, Any]] = {}
    scorer = Scorer(store)
    for steps in (1, 3):
        name = (f"oracle: {steps} step{'s' * (steps > 1)} of α {alpha / steps:g} along the "
                "true frame-0 gradient")
        rows[name] = scorer.theta(detector, cache, oracle_theta(detector, alpha / steps, steps))
    for steps, a in (premise_alphas or {}).items():
        name = (f"premise (P): {steps} step{'s' * (steps > 1)} of α {a:g} along the true "
                "gradient of a random walk's later frames (no frame-0 label)")
        rows[name] = scorer.theta(detector, cache, premise_theta(detector, cache, a, steps,
                                                                 seed))
    if finetuned is not None:
        rows["θ fine-tuned on the training tasks' frame 0, no adaptation"] = scorer.theta(
            detector, cache, lambda f: (finetuned, False))
    tables = reach_tables(store, cache, detector.detector, progress)
    best = most_reaching(tables, cache.depth)
    policies = {}
    for name, (method, run_cache) in runs.items():
        if method.name == "interactron":  # the one method whose policy is learned
            with torch.no_grad():
                policies[f"{name}'s policy"] = [
                    method.rollout(run_cache, t, trajectory_rng(seed, t))
                    for t in range(run_cache.num_tasks)]
        rollout = method.rollout
        method.rollout = lambda c, task, rng: best[task]  # type: ignore[method-assign]
        try:
            rows[f"{name}, a perfect explorer (the most-reaching trajectory)"] = \
                scorer.method(method, run_cache, seed)
        finally:
            method.rollout = rollout  # type: ignore[method-assign]
    return {"rows": [{"row": name, **m} for name, m in rows.items()],  # a list keeps the order
            "reach": policy_reach(tables, cache.depth, policies)}

