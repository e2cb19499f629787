"""Headroom: what could adaptation gain at most, and how much is just training on task data?

    python -m interactron.experiments headroom [--config configs/cpu.yaml]
        [--store data/cpu_val] [--parts oracle,finetune,policy] [--run RUN ...] [--out FILE]

The ceilings themselves are :mod:`interactron.experiments.ceilings` (the study's
``--ablations headroom`` scores the same ones); this sweeps them more widely. Scored on the
validation scenes by default (``--store``), each row with its paired-
bootstrap 95 % interval of the AP50 gain over the frozen detector (in points):
(a) oracle: θ stepped along the *true* frame-0 gradient ∇θ L_det(θ, f₀) — the labels of the
    task being evaluated, a ceiling rather than a method — for several α and 1 or 3 steps,
    for both choices of θ (``adapt.theta``); also the gradient of the class term alone.
(P) premise: θ stepped along the true gradient of the detection loss of a random trajectory's
    *later* frames only, with their own labels (frame 0's are never read): the paper's
    premise that training on the other frames of a place helps frame 0, with the supervision
    made perfect — what a learned loss stands in for; 1 and 3 steps over a grid of α.
(b) finetune: θ trained on the training tasks with the detection loss and no adaptation, on
    frame 0 only or on any stored state (how much of a method's gain is in-domain data).
(c) policy: each trained run (``--run``) on its own policy's trajectories, on the best and
    on the worst of each task's 4ⁿ trajectories (chosen with frame 0's labels, by the run's
    frame-0 loss: what a perfect policy would give that model).
"""

from __future__ import annotations

import itertools
import time
from pathlib import Path
from typing import Any

import numpy as np
import torch

from interactron.checkpoint import load_detector
from interactron.config import load_config
from interactron.data.features import FeatureCache, build_cache
from interactron.data.store import Store
from interactron.data.tree import follow
from interactron.evaluation import trajectory_rng
from interactron.experiments.ceilings import (
    STEP_ALPHAS,
    finetune_theta,
    oracle_theta,
    premise_theta,
)
from interactron.experiments.flags import comma_choices, out_path, parser, setup
from interactron.experiments.results import Result, gain_rows, new_result, row, write_result
from interactron.experiments.scoring import Scorer, task_results
from interactron.methods import load_method
from interactron.methods.base import Method, Params, task_slice
from interactron.stats import interval_text
from interactron.train import build_fresh, prepare

ALPHAS = (3e-4, 1e-3, 3e-3, 0.01, 0.03, 0.1)
PARTS = ("oracle", "premise", "finetune", "policy")  # what --parts chooses among


def bare_method(cfg: Any) -> Method:
    """An untrained Interactron-Rand around the config's detector: its θ, decoder and
    criterion are all the oracle needs, so no training store is read."""
    detector, _, meta = load_detector(cfg.train.detector)
    return build_fresh(cfg, "interactron-rand", detector, len(meta["categories"]),
                       cfg.collect.depth + 1, 1)


class Table:
    """Rows scored against the frozen detector on one store, printed as they come."""

    def __init__(self, scorer: Scorer, frozen: list[dict[str, Any]], result: Result) -> None:
        self.scorer, self.frozen, self.result = scorer, scorer.matches(frozen), result

    def add(self, group: str, name: str, results: list[dict[str, Any]], seconds: float) -> None:
        m = self.scorer.matches(results)
        ci = self.scorer.gain(m, self.frozen)
        ap = m.ap()
        scenes = self.scorer.store.root.name
        self.result.rows.extend([row(f"{group}: {name}", scenes, k, float(v[0]), group=group,
                                     seconds=seconds) for k, v in ap.items()])
        self.result.rows.extend(gain_rows(f"{group}: {name}", scenes, ci, group=group))
        print(f"{group:24s} {name:44s} AP50 {ap['AP50'][0]:.3f} {interval_text(ci['AP50'])}"
              f"  AP {ap['AP'][0]:.3f}  AP75 {ap['AP75'][0]:.3f}  {seconds:.0f} s", flush=True)


def oracle(method: Method, cache: FeatureCache, table: Table, group: str) -> None:
    """(a) θ stepped along the true frame-0 gradient (all terms, and the class term alone)."""
    crit = method.criterion
    weights = crit.w_bbox, crit.w_giou
    for terms in ("all terms", "class term"):
        crit.w_bbox, crit.w_giou = weights if terms == "all terms" else (0.0, 0.0)
        for steps, alpha in itertools.product((1, 3), ALPHAS):
            if terms == "class term" and steps > 1:
                continue

            stepped = oracle_theta(method, alpha, steps)
            t0 = time.perf_counter()
            table.add(group, f"oracle, {terms}, {steps} step(s) of alpha {alpha:g}",
                      table.scorer.theta(method, cache, stepped)["results"],
                      time.perf_counter() - t0)
    crit.w_bbox, crit.w_giou = weights


def premise(method: Method, cache: FeatureCache, table: Table, group: str, seed: int) -> None:
    """(P) θ stepped along the true gradient of a random trajectory's later frames."""
    for steps, alpha in itertools.product((1, 3), STEP_ALPHAS):
        t0 = time.perf_counter()
        table.add(group, f"premise, later frames, {steps} step(s) of alpha {alpha:g}",
                  table.scorer.theta(method, cache, premise_theta(method, cache, alpha, steps,
                                                                  seed))["results"],
                  time.perf_counter() - t0)


def finetune(method: Method, train_cache: FeatureCache, cache: FeatureCache, table: Table,
             group: str, epochs: int, lr: float, batch: int, clip: float, seed: int) -> None:
    """(b) θ trained on the training tasks' frames with L_det (Adam, linear decay), scored
    after every epoch."""
    for states in ("frame 0", "any stored state"):
        t0 = time.perf_counter()

        def score(epoch: int, theta: Params, states: str = states, t0: float = t0) -> None:
            table.add(group, f"fine-tuned on {states}, epoch {epoch}",
                      table.scorer.theta(method, cache, lambda f: (theta, False))["results"],
                      time.perf_counter() - t0)

        finetune_theta(method, train_cache, epochs, lr, batch, clip, seed,
                       any_state=states != "frame 0", each_epoch=score)


def policy_ceiling(run: str, cache: FeatureCache, table: Table, trajectories: int,
                   seed: int = 0) -> None:
    """(c) ``run`` on its own policy's trajectories, and on the best and worst of each task's
    4ⁿ trajectories (of ``trajectories`` of them drawn at random per task, when fewer)."""
    model = load_method(run)
    every = [list(a) for a in itertools.product(range(model.n_actions), repeat=cache.depth)]
    if trajectories < len(every):
        rng = np.random.default_rng(seed)
        every = [every[i] for i in sorted(rng.choice(len(every), trajectories, replace=False))]
    picks: dict[str, list[dict[str, Any]]] = {"own policy": [], "best trajectory": [],
                                              "worst trajectory": []}
    t0 = time.perf_counter()
    for task in range(cache.num_tasks):
        with torch.no_grad():
            states = model.rollout(cache, task, trajectory_rng(model.cfg.seed, task))
            own = model.predict(cache.gather([task], [states]))
        picks["own policy"] += task_results(model.detector, own, [task])
        losses, outs = [], []
        for start in range(0, len(every), 64):
            chunk = every[start:start + 64]
            frames = cache.gather([task] * len(chunk), [follow(cache.tree(task), a)
                                                        for a in chunk])
            with torch.no_grad():
                out = model.predict(frames)
                losses += [model.detection_loss(task_slice(out, i), [frames.targets[0][0]])
                           .item() for i in range(len(chunk))]
            outs.append(out)
        for name, k in (("best trajectory", int(np.argmin(losses))),
                        ("worst trajectory", int(np.argmax(losses)))):
            out = task_slice(outs[k // 64], k % 64)
            picks[name] += task_results(model.detector, out, [task])
    for name, results in picks.items():
        table.add(f"policy: {Path(run).name}", f"{model.name}, {name} ({len(every)} "
                  "trajectories a task)" if name != "own policy" else f"{model.name}, {name}",
                  results,
                  time.perf_counter() - t0)


def measure(config: str, store_path: str, detector: str, runs: list[str], parts: set[str],
            thetas: list[str], epochs: int, trajectories: int, resamples: int) -> Result:
    """The rows of each of ``parts`` (:data:`PARTS`) on ``store_path``'s test split over
    ``detector``, for each choice of θ in ``thetas`` (``adapt.theta``); ``runs``: the trained
    runs of the policy part. Printed as they come."""
    store = Store(store_path)
    scorer = Scorer(store, resamples=resamples)
    result = new_result("headroom", [store_path, detector, *runs],
                        load_config(config).to_dict())
    table: Table | None = None
    for theta in thetas:
        if not parts & {"oracle", "premise", "finetune"}:
            break
        cfg = load_config(config, [f"train.detector={detector}", f"adapt.theta={theta}"])
        if "finetune" in parts:  # the training tasks' cache is needed only to fine-tune
            method, _, train_cache, _ = prepare(cfg, "interactron-rand", progress=True)
        else:
            method = bare_method(cfg)
        method.eval()
        cache = build_cache(method.detector, detector, store, "test", progress=True)
        if table is None:
            fixed = {k: v.detach() for k, v in method.theta().items()}
            table = Table(scorer, scorer.theta(method, cache, lambda f, p=fixed: (p, False))
                          ["results"], result)
            base = table.frozen.ap()
            print(f"{store.root}: {cache.num_tasks} tasks; frozen detector AP50 "
                  f"{base['AP50'][0]:.3f} AP {base['AP'][0]:.3f} AP75 {base['AP75'][0]:.3f}")
        if "oracle" in parts:
            oracle(method, cache, table, f"(a) {theta}")
        if "premise" in parts:
            premise(method, cache, table, f"(P) {theta}", cfg.seed)
        if "finetune" in parts and theta == "decoder_and_class_head":
            t = cfg.train
            finetune(method, train_cache, cache, table, "(b) fine-tuning", epochs,
                     t.lr_detector, t.batch_size, t.grad_clip, cfg.seed)
    if "policy" in parts:
        det = load_method(detector)
        cache = build_cache(det.detector, detector, store, "test", progress=True)
        if table is None:
            fixed = {k: v.detach() for k, v in det.theta().items()}
            table = Table(scorer, scorer.theta(det, cache, lambda f: (fixed, False))["results"],
                          result)
        for run in runs:
            policy_ceiling(run, cache, table, trajectories)
    return result


def main(argv: list[str] | None = None) -> None:
    ap = parser("headroom", __doc__, "config", "store", "detector", "run", "resamples", "out",
                "threads")
    ap.add_argument("--parts", default="oracle,finetune", help=", ".join(PARTS))
    ap.add_argument("--theta", default="decoder_and_class_head,decoder_and_heads",
                    help="the choices of θ (adapt.theta) the oracle, premise and finetune "
                         "parts step, comma-separated")
    ap.add_argument("--epochs", type=int, default=6, help="finetune epochs")
    ap.add_argument("--trajectories", type=int, default=256,
                    help="policy: trajectories a task to choose the best of (random subset)")
    args = setup(ap.parse_args(argv))
    parts = comma_choices(args.parts, PARTS, "--parts")
    result = measure(args.config, args.store, args.detector, args.run, parts,
                     args.theta.split(","), args.epochs, args.trajectories, args.resamples)
    print(f"wrote {write_result(result, out_path(args, args.store))}")


if __name__ == "__main__":
    main()
