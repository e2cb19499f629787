"""Headroom: what could adaptation gain at most, and how much is just training on task data?

    python benchmarks/headroom.py [--config configs/cpu.yaml] [--eval-config configs/cpu_val.yaml]
        [--parts oracle,finetune,policy] [--runs RUN ...] [--out headroom.json]

Scored on the validation scenes by default (``--eval-config``), each row with its paired-
bootstrap 95 % interval of the AP50 gain over the frozen detector (in points):
(a) oracle: θ stepped along the *true* frame-0 gradient ∇θ L_det(θ, f₀) — the labels of the
    task being evaluated, a ceiling rather than a method — for several α and 1 or 3 steps,
    for both choices of θ (``adapt.theta``); also the gradient of the class term alone.
(b) finetune: θ trained on the training tasks with the detection loss and no adaptation, on
    frame 0 only or on any stored state (how much of a method's gain is in-domain data).
(c) policy: each trained run (``--runs``) on its own policy's trajectories, on the best and
    on the worst of each task's 4ⁿ trajectories (chosen with frame 0's labels, by the run's
    frame-0 loss: what a perfect policy would give that model).
"""

from __future__ import annotations

import argparse
import itertools
import json
import time
from pathlib import Path
from typing import Any

import numpy as np
import torch

from interactron.checkpoint import load_detector
from interactron.coco import to_coco_results
from interactron.config import load_config
from interactron.data.features import FeatureCache, build_cache
from interactron.data.store import Store
from interactron.data.tree import follow
from interactron.evaluation import trajectory_rng
from interactron.headroom import finetune_theta, frame0_results, oracle_theta
from interactron.methods import load_method
from interactron.methods.base import Method, Params, task_slice
from interactron.stats import Matches, interval_text, paired_bootstrap
from interactron.train import build_fresh, prepare

ROOT = Path(__file__).parents[1]
ALPHAS = (3e-4, 1e-3, 3e-3, 0.01, 0.03, 0.1)


def bare_method(cfg: Any) -> Method:
    """An untrained Interactron-Rand around the config's detector: its θ, decoder and
    criterion are all the oracle needs, so no training store is read."""
    detector, _, meta = load_detector(cfg.train.detector)
    return build_fresh(cfg, "interactron-rand", detector, len(meta["categories"]),
                       cfg.collect.depth + 1, 1)


class Table:
    """Rows scored against the frozen detector on one store, printed as they come."""

    def __init__(self, gt: dict[str, Any], frozen: list[dict[str, Any]], resamples: int
                 ) -> None:
        self.gt, self.frozen, self.resamples = gt, Matches(gt, frozen), resamples
        self.rows: list[dict[str, Any]] = []

    def add(self, group: str, name: str, results: list[dict[str, Any]], seconds: float) -> None:
        m = Matches(self.gt, results)
        ci = paired_bootstrap(m, self.frozen, self.resamples)
        ap = m.ap()
        self.rows.append({"group": group, "row": name, **{k: float(v[0]) for k, v in ap.items()},
                          **{f"{k}_gain": v for k, v in ci.items()}, "seconds": seconds})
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
                      frame0_results(method, cache, stepped), time.perf_counter() - t0)
    crit.w_bbox, crit.w_giou = weights


def finetune(method: Method, train_cache: FeatureCache, cache: FeatureCache, table: Table,
             group: str, epochs: int, lr: float, batch: int, clip: float, seed: int) -> None:
    """(b) θ trained on the training tasks' frames with L_det (Adam, linear decay), scored
    after every epoch."""
    for states in ("frame 0", "any stored state"):
        t0 = time.perf_counter()

        def score(epoch: int, theta: Params, states: str = states, t0: float = t0) -> None:
            table.add(group, f"fine-tuned on {states}, epoch {epoch}",
                      frame0_results(method, cache, lambda f: (theta, False)),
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
        picks["own policy"] += to_coco_results(model.detector.detections(own), [task + 1])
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
            picks[name] += to_coco_results(model.detector.detections(out), [task + 1])
    for name, results in picks.items():
        table.add(f"policy: {Path(run).name}", f"{model.name}, {name} ({len(every)} "
                  "trajectories a task)" if name != "own policy" else f"{model.name}, {name}",
                  results,
                  time.perf_counter() - t0)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--config", default=str(ROOT / "configs" / "cpu.yaml"))
    ap.add_argument("--eval-config", default=str(ROOT / "configs" / "cpu_val.yaml"),
                    help="the store scored on (its test split): the validation scenes")
    ap.add_argument("--detector", default=str(ROOT / "checkpoints" / "cpu" / "detector"))
    ap.add_argument("--parts", default="oracle,finetune", help="oracle, finetune, policy")
    ap.add_argument("--runs", nargs="*", default=[], help="trained runs for --parts policy")
    ap.add_argument("--epochs", type=int, default=6, help="finetune epochs")
    ap.add_argument("--trajectories", type=int, default=256,
                    help="policy: trajectories a task to choose the best of (random subset)")
    ap.add_argument("--resamples", type=int, default=1000)
    ap.add_argument("--out", default=None, help="JSON of every row")
    args = ap.parse_args()
    torch.set_num_threads(1)
    parts = set(args.parts.split(","))
    store = Store(load_config(args.eval_config).store)
    gt = json.loads(store.coco_path("test_frame0").read_text())
    table: Table | None = None
    for theta in ("decoder_and_class_head", "decoder_and_heads"):
        if not parts & {"oracle", "finetune"}:
            break
        cfg = load_config(args.config, [f"train.detector={args.detector}",
                                        f"adapt.theta={theta}"])
        if "finetune" in parts:  # the training tasks' cache is needed only to fine-tune
            method, _, train_cache, _ = prepare(cfg, "interactron-rand", progress=True)
        else:
            method = bare_method(cfg)
        method.eval()
        cache = build_cache(method.detector, args.detector, store, "test", progress=True)
        if table is None:
            fixed = {k: v.detach() for k, v in method.theta().items()}
            table = Table(gt, frame0_results(method, cache, lambda f, p=fixed: (p, False)),
                          args.resamples)
            base = table.frozen.ap()
            print(f"{store.root}: {cache.num_tasks} tasks; frozen detector AP50 "
                  f"{base['AP50'][0]:.3f} AP {base['AP'][0]:.3f} AP75 {base['AP75'][0]:.3f}")
        if "oracle" in parts:
            oracle(method, cache, table, f"(a) {theta}")
        if "finetune" in parts and theta == "decoder_and_class_head":
            t = cfg.train
            finetune(method, train_cache, cache, table, "(b) fine-tuning", args.epochs,
                     t.lr_detector, t.batch_size, t.grad_clip, cfg.seed)
    if "policy" in parts:
        det = load_method(args.detector)
        cache = build_cache(det.detector, args.detector, store, "test", progress=True)
        if table is None:
            fixed = {k: v.detach() for k, v in det.theta().items()}
            table = Table(gt, frame0_results(det, cache, lambda f: (fixed, False)),
                          args.resamples)
        for run in args.runs:
            policy_ceiling(run, cache, table, args.trajectories)
    if args.out and table is not None:
        Path(args.out).write_text(json.dumps(table.rows, indent=1))


if __name__ == "__main__":
    main()
