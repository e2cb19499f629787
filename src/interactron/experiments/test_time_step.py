"""Step size of the hand-designed test-time baselines (TENT, pseudo-labels), on TRAINING tasks.

    python -m interactron.experiments test_time_step --method tent --run runs/cpu/detector
    python -m interactron.experiments test_time_step --method multi-frame-pseudo-label \\
        --run runs/cpu/multi-frame/seed0

Prints frame-0 AP50 / AP of the first ``--tasks`` training tasks for each step size (0 = no
adaptation), so the value in the config's ``tent`` or ``pseudo_label`` section is chosen without
seeing test tasks.
"""

from __future__ import annotations

import time
from pathlib import Path

from interactron.checkpoint import detector_of
from interactron.data.features import build_cache
from interactron.data.store import Store
from interactron.experiments.flags import out_path, parser, setup
from interactron.experiments.results import Result, new_result, row, write_result
from interactron.experiments.scoring import Scorer
from interactron.methods import load_method


def measure(method: str, runs: list[str], steps: list[float], tasks: int) -> Result:
    """Frame-0 AP50 and AP of the test-time ``method`` around each run on its first ``tasks``
    training tasks (0: all), at each step size of ``steps``."""
    section = "tent" if method == "tent" else "pseudo_label"
    result = new_result("test_time_step", runs, method=method)
    for run in runs:
        model = load_method(run, method)
        store = Store(model.cfg.store)
        cache = build_cache(model.detector, detector_of(run), store, "train",
                            model.cfg.train.feature_dtype, progress=False)
        scorer = Scorer(store, "train")
        print(f"{method} around {run} on the first {tasks} training tasks")
        print(f"{'step':>8} {'AP50':>7} {'AP':>7} {'s':>5}")
        for lr in steps:
            model = load_method(run, method, {section: {"lr": lr}})
            t0 = time.perf_counter()
            m = scorer.method(model, cache, model.cfg.seed, limit=tasks or None)
            result.rows.extend(row(f"{Path(run).name}, {section}.lr {lr:g}", "train", k, m[k])
                               for k in ("AP50", "AP"))
            print(f"{lr:>8g} {m['AP50']:>7.4f} {m['AP']:>7.4f} "
                  f"{time.perf_counter() - t0:>5.0f}", flush=True)
    return result


def main(argv: list[str] | None = None) -> None:
    ap = parser("test_time_step", __doc__, "run", "tasks", "out", "threads", run=...,
                tasks=200)
    ap.add_argument("--method", choices=("tent", "multi-frame-pseudo-label"), required=True)
    ap.add_argument("--steps", default="0,0.001,0.01,0.1,1,10")
    args = setup(ap.parse_args(argv))
    result = measure(args.method, args.run, [float(x) for x in args.steps.split(",")],
                     args.tasks)
    print(f"wrote {write_result(result, out_path(args, args.method))}")


if __name__ == "__main__":
    main()
