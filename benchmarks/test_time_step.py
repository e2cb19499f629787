"""Step size of the hand-designed test-time baselines (TENT, pseudo-labels), on TRAINING tasks.

    python benchmarks/test_time_step.py --method tent --checkpoint runs/cpu/detector
    python benchmarks/test_time_step.py --method multi-frame-pseudo-label \\
        --checkpoint runs/cpu/multi-frame/seed0

Prints frame-0 AP50 / AP of the first ``--tasks`` training tasks for each step size (0 = no
adaptation), so the value in the config's ``adapt`` section is chosen without seeing test tasks.
"""

from __future__ import annotations

import argparse
import time

import torch

from interactron.checkpoint import detector_of
from interactron.data.features import build_cache
from interactron.data.store import Store
from interactron.evaluation import evaluate_method
from interactron.methods import load_method


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--method", choices=("tent", "multi-frame-pseudo-label"), required=True)
    ap.add_argument("--checkpoint", required=True)
    ap.add_argument("--tasks", type=int, default=200)
    ap.add_argument("--steps", default="0,0.001,0.01,0.1,1,10")
    args = ap.parse_args()
    torch.set_num_threads(1)
    model = load_method(args.checkpoint, args.method)
    store = Store(model.cfg.store)
    cache = build_cache(model.detector, detector_of(args.checkpoint), store, "train",
                        model.cfg.train.feature_dtype, progress=False)
    field = "tent_lr" if args.method == "tent" else "pseudo_lr"
    print(f"{args.method} on the first {args.tasks} training tasks")
    print(f"{'step':>8} {'AP50':>7} {'AP':>7} {'s':>5}")
    for lr in (float(x) for x in args.steps.split(",")):
        model = load_method(args.checkpoint, args.method, {field: lr})
        t0 = time.perf_counter()
        m = evaluate_method(model, cache, store, "train", model.cfg.seed, limit=args.tasks)
        print(f"{lr:>8g} {m['AP50']:>7.4f} {m['AP']:>7.4f} {time.perf_counter() - t0:>5.0f}",
              flush=True)


if __name__ == "__main__":
    main()
