"""Several seeds of one method against the frozen detector and against other methods' seeds,
paired bootstrap over tasks, on the validation, held-out and test scenes:

    python -m interactron.experiments seed_gains --run R0 R1 R2 [--against NAME=S0,S1,S2 ...]

Run i is scored with policy seed i (its episodes are those of its training seed), and so is
the i-th checkpoint of each comparison; a comparison of one checkpoint is scored at every seed
(a test-time baseline's random rollouts: ``checkpoints/cpu/detector@view-teacher``), and
``{s}`` in it stands for the seed. A gain of
several runs is that of their mean AP on the same resampled tasks. E.g. the view prior's row
of the findings (docs/findings.md), after the ``lever`` experiment has trained its seeds:

    python -m interactron.experiments seed_gains \\
      --run runs/prior/interactron-rand-0.1{,-seed1,-seed2} \\
      --against view-teacher=checkpoints/cpu/detector@view-teacher \\
      --against paper-form=runs/study/interactron-rand/seed{s}
"""

from __future__ import annotations

import numpy as np

from interactron.data.store import Store
from interactron.evaluation import evaluate_checkpoint
from interactron.experiments.flags import out_path, parser, setup
from interactron.experiments.results import Result, gain_rows, new_result, row, write_result
from interactron.experiments.scenes import SCENES
from interactron.experiments.scoring import Scorer
from interactron.stats import Matches, interval_text


def scored(spec: str, scorer: Scorer, seed: int, other: bool) -> tuple[float, Matches]:
    """AP50 and matches of ``RUN`` or ``RUN@BASELINE`` with policy seed ``seed``."""
    run, _, baseline = spec.partition("@")
    r = evaluate_checkpoint(run, scorer.store, seed, baseline or None, other_scenes=other,
                            with_results=True)
    return r["AP50"], scorer.matches(r["results"])


def measure(runs: list[str], groups: dict[str, list[str]], stores: list[str], detector: str,
            resamples: int) -> Result:
    """The runs' mean AP50 and their gains over ``detector`` and over each group of ``groups``
    (name -> checkpoints, one or one a run) on each of ``stores`` (validation, held out,
    test), paired bootstrap over tasks with ``resamples`` resamples."""
    scene_stores = {scenes: (path, config is not None)  # other scenes than the test split's
                    for (scenes, (_, config)), path in zip(SCENES.items(), stores, strict=True)}
    result = new_result("seed_gains", stores, runs=runs, against=groups)
    for scenes, (path, other) in scene_stores.items():
        scorer = Scorer(Store(path), resamples=resamples)
        ours = [scored(r, scorer, s, other) for s, r in enumerate(runs)]
        ap50 = np.array([a for a, _ in ours])
        g = scorer.gain([m for _, m in ours], [scored(detector, scorer, 0, other)[1]])
        result.rows.append(row("the runs' mean", scenes, "AP50", ap50.mean(), seeds=len(ap50),
                               std=float(ap50.std())))
        result.rows.extend(gain_rows("the runs over the frozen detector", scenes, g))
        line = (f"{scenes}: AP50 {', '.join(f'{a:.3f}' for a in ap50)} = {ap50.mean():.3f} ± "
                f"{ap50.std():.3f}; over the detector AP50 {interval_text(g['AP50'])} AP "
                f"{interval_text(g['AP'])} AP75 {interval_text(g['AP75'])}")
        for name, specs in groups.items():
            theirs = [scored(specs[s % len(specs)].replace("{s}", str(s)), scorer, s, other)[1]
                      for s in range(len(runs))]
            gain = scorer.gain([m for _, m in ours], theirs)["AP50"]
            result.rows.extend(gain_rows(f"the runs over {name}", scenes, {"AP50": gain}))
            line += f"; over {name} AP50 {interval_text(gain)}"
        print(line, flush=True)
    return result


def main(argv: list[str] | None = None) -> None:
    ap = parser("seed_gains", __doc__, "run", "detector", "resamples", "out", "threads",
                run=...)
    ap.add_argument("--against", action="append", default=[], metavar="NAME=S0,S1,...",
                    help="another method's checkpoints (one: scored at every seed)")
    ap.add_argument("--stores", default=",".join(store for store, _ in SCENES.values()),
                    metavar="VAL,HOLDOUT,TEST", help="the validation, held-out and test "
                    "stores (the test split of the last is scored; default: the cpu preset's; "
                    "the local world's: data/local_val,data/local_holdout,data/local)")
    args = setup(ap.parse_args(argv))
    stores = args.stores.split(",")
    if len(stores) != len(SCENES):
        ap.error(f"--stores: give {len(SCENES)} stores (validation, held out, test), "
                 f"not {len(stores)}")
    groups = {}
    for item in args.against:
        name, _, specs = item.partition("=")
        groups[name] = specs.split(",")
        if len(groups[name]) not in (1, len(args.run)):
            ap.error(f"--against {name}: give 1 or {len(args.run)} checkpoints")
    result = measure(args.run, groups, stores, args.detector, args.resamples)
    print(f"wrote {write_result(result, out_path(args, 'seeds'))}")


if __name__ == "__main__":
    main()
