"""The gate of a world: the ceilings that need no method, beside the targets a world must meet.

    python -m interactron.experiments gate [--store data/cpu_val] [--detector DIR]
        [--skip-views] [--out FILE.json]

Measured with the frozen detector (pretrained on the world) on the validation scenes, before
any meta-training. A world is tuned against these rows only, never against a method's score:

- **single-frame AP50** on frame 0: between 0.40 and 0.55 (the paper's DETR: 0.448);
- **(P), the premise**: θ stepped along the true gradient of a random walk's *later* frames
  with their own labels (frame 0's never read), the best of 1 and 3 steps over
  :data:`~interactron.experiments.ceilings.STEP_ALPHAS`: at least +10 AP50, its interval
  clear of 0;
- **one true frame-0 step** (the oracle), the best α of the same grid: at least +12;
- **the views, the detector's own classes**: its detections in the later views (score ≥ the
  view teacher's threshold), associated with frame 0 through the instance ids, rescored:
  along a random trajectory at least +6, over the whole tree at least +12 (the
  ``view_ceiling`` experiment's rows, run in a subprocess; ``--skip-views`` leaves them out).

Each row prints its AP50 gain over the frozen detector with the paired-bootstrap 95 %
interval over tasks, its target and whether it passes.
"""

from __future__ import annotations

import subprocess
import sys
import tempfile
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from interactron.data.features import build_cache
from interactron.data.store import Store
from interactron.experiments.ceilings import STEP_ALPHAS, oracle_theta, premise_theta
from interactron.experiments.flags import out_path, parser, setup
from interactron.experiments.results import Result, new_result, read_result, row, write_result
from interactron.experiments.scoring import Scorer
from interactron.methods import load_method
from interactron.stats import Matches, interval_text

VIEWS = {  # gate row -> the view_ceiling row it reads
    "views, own classes, random trajectory":
        "perfect association, own classes (score >= {t:g}): rescore: marked pairs +2 logits",
    "views, own classes, whole tree":
        "perfect association, own classes (score >= {t:g}), whole tree: rescore: marked pairs "
        "+2 logits",
}


@dataclass(frozen=True)
class Target:
    """What a gate row must reach: a value in [low, high], and optionally an interval whose
    low end is above 0."""

    low: float
    high: float = float("inf")
    clear_of_zero: bool = False

    def passes(self, value: float, ci_low: float | None) -> bool:
        """Whether ``value`` (and the interval's low end ``ci_low``) meet the target."""
        inside = self.low <= value <= self.high
        return inside and (not self.clear_of_zero or (ci_low is not None and ci_low > 0))

    def text(self) -> str:
        """The target as a person reads it."""
        if self.high < float("inf"):
            return f"{self.low:g}–{self.high:g}"
        return f">= +{self.low:g}" + (", interval > 0" if self.clear_of_zero else "")


TARGETS = {"single-frame AP50": Target(0.40, 0.55),
           "premise (P)": Target(10.0, clear_of_zero=True),
           "one true frame-0 step": Target(12.0),
           "views, own classes, random trajectory": Target(6.0),
           "views, own classes, whole tree": Target(12.0)}


def best_gain(scorer: Scorer, frozen: Matches, candidates: dict[str, list[dict[str, Any]]]
              ) -> tuple[str, dict[str, float]]:
    """The candidate (name -> COCO results) with the largest AP50 gain over ``frozen``, and
    its gain with the paired interval (points)."""
    gains = {name: scorer.gain(scorer.matches(r), frozen)["AP50"]
             for name, r in candidates.items()}
    name = max(gains, key=lambda n: gains[n]["gain"])
    return name, {k: 100 * v for k, v in gains[name].items()}


def view_rows(views: Result, threshold: float) -> dict[str, dict[str, float]]:
    """The gate's view rows from a ``view_ceiling`` result: each one's AP50 gain (points)."""
    found = {}
    for gate_name, name in VIEWS.items():
        want = name.format(t=threshold)
        hits = [r for r in views.rows if r["name"] == want and r["metric"] == "AP50 gain"]
        if not hits:
            raise ValueError(f"the view_ceiling result has no row '{want}'; run it without "
                             "--geometric-only")
        found[gate_name] = {"gain": hits[0]["value"], "lo": hits[0]["ci_low"],
                            "hi": hits[0]["ci_high"], "from": want}
    return found


def run_views(store: str, detector: str, resamples: int, threads: int) -> Result:
    """The ``view_ceiling`` experiment on ``store``, in its own process; its result."""
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp) / "views.json"
        subprocess.run([sys.executable, "-m", "interactron.experiments", "view_ceiling",
                        "--store", store, "--detector", detector, "--resamples",
                        str(resamples), "--threads", str(threads), "--out", str(out)],
                       check=True)
        return read_result(out)


def measure(store_path: str, detector: str, resamples: int, seed: int, skip_views: bool,
            threads: int) -> Result:
    """Every gate row on ``store_path``'s test split with the frozen ``detector``, printed
    with its target (``skip_views``: without the view rows, whose subprocess takes
    ``threads``); the result, ``passes`` in its extra."""
    store = Store(store_path)
    method = load_method(detector).eval()
    cache = build_cache(method.detector, detector, store, "test", progress=True)
    scorer = Scorer(store, resamples=resamples)
    theta = {k: v.detach() for k, v in method.theta().items()}
    frozen_results = scorer.theta(method, cache, lambda f: (theta, False))["results"]
    frozen = scorer.matches(frozen_results)
    ap50 = float(frozen.ap()["AP50"][0])
    result = new_result("gate", [store_path, detector], method.cfg.to_dict())
    scenes = store.root.name
    rows: dict[str, tuple[float, float | None, float | None, str]] = {
        "single-frame AP50": (ap50, None, None, "the frozen detector")}
    premise = {f"{s} step(s) of alpha {a:g}":
               scorer.theta(method, cache, premise_theta(method, cache, a, s, seed))
               ["results"] for s in (1, 3) for a in STEP_ALPHAS}
    name, g = best_gain(scorer, frozen, premise)
    rows["premise (P)"] = (g["gain"], g["lo"], g["hi"], name)
    oracle = {f"1 step of alpha {a:g}": scorer.theta(method, cache, oracle_theta(method, a))
              ["results"] for a in STEP_ALPHAS}
    name, g = best_gain(scorer, frozen, oracle)
    rows["one true frame-0 step"] = (g["gain"], g["lo"], g["hi"], name)
    if not skip_views:
        views = run_views(store_path, detector, resamples, threads)
        threshold = method.cfg.view_teacher.threshold
        for gate_name, v in view_rows(views, threshold).items():
            rows[gate_name] = (v["gain"], v["lo"], v["hi"], v["from"])
    print(f"{store_path}: {cache.num_tasks} tasks; the gate (AP50 gains in points over the "
          "frozen detector, paired 95 % intervals over tasks)")
    for gate_name, (value, lo, hi, how) in rows.items():
        target = TARGETS[gate_name]
        ok = target.passes(value, lo)
        shown = f"{value:.3f}" if lo is None else interval_text(
            {"gain": value, "lo": lo, "hi": hi}, scale=1.0)
        print(f"  {gate_name:40s} {shown:24s} target {target.text():22s} "
              f"{'pass' if ok else 'FAIL'}  ({how})")
        result.rows.append(row(gate_name, scenes, "AP50" if lo is None else "AP50 gain",
                               value, None if lo is None else (lo, hi), target=target.text(),
                               passes=ok, chosen=how))
    result.extra["passes"] = all(r["passes"] for r in result.rows)
    return result


def main(argv: list[str] | None = None) -> None:
    ap = parser("gate", __doc__, "store", "detector", "resamples", "seed", "out", "threads")
    ap.add_argument("--skip-views", action="store_true",
                    help="leave out the view rows (the view_ceiling experiment, the slow part)")
    args = setup(ap.parse_args(argv))
    result = measure(args.store, args.detector, args.resamples, args.seed, args.skip_views,
                     args.threads)
    print(f"{'passes' if result.extra['passes'] else 'fails'} the gate; wrote "
          f"{write_result(result, out_path(args, args.store))}")


if __name__ == "__main__":
    main()
