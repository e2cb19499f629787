"""Several seeds of one method against the frozen detector and against other methods' seeds,
paired bootstrap over tasks, on the validation, held-out and test scenes:

    python benchmarks/seed_gains.py --runs R0 R1 R2 [--against NAME=S0,S1,S2 ...]

Run i is scored with policy seed i (its episodes are those of its training seed), and so is
the i-th checkpoint of each comparison; a comparison of one checkpoint is scored at every seed
(a test-time baseline's random rollouts: ``checkpoints/cpu/detector@view-teacher``), and
``{s}`` in it stands for the seed. A gain of
several runs is that of their mean AP on the same resampled tasks. E.g. the view prior's line
of docs/headroom.md, after ``benchmarks/lever.sh`` has trained its seeds:

    python benchmarks/seed_gains.py --runs runs/prior/interactron-rand-0.1{,-seed1,-seed2} \\
      --against view-teacher=checkpoints/cpu/detector@view-teacher \\
      --against paper-form=runs/study/interactron-rand/seed{s}
"""

from __future__ import annotations

import argparse
import json

import numpy as np

from interactron.data.store import Store
from interactron.evaluation import evaluate_checkpoint
from interactron.stats import Matches, interval_text, paired_bootstrap

DET = "checkpoints/cpu/detector"
SCENES = (("val", "data/cpu_val", True), ("holdout", "data/cpu_holdout", True),
          ("test", "data/cpu", False))


def scored(spec: str, store: Store, seed: int, other: bool, gt: dict) -> tuple[float, Matches]:
    """AP50 and matches of ``RUN`` or ``RUN@BASELINE`` with policy seed ``seed``."""
    run, _, baseline = spec.partition("@")
    r = evaluate_checkpoint(run, store, seed, baseline or None, other_scenes=other,
                            with_results=True)
    return r["AP50"], Matches(gt, r["results"])


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", nargs="+", required=True, help="the seeds of the method")
    ap.add_argument("--against", action="append", default=[], metavar="NAME=S0,S1,...",
                    help="another method's checkpoints (one: scored at every seed)")
    args = ap.parse_args()
    groups = {}
    for item in args.against:
        name, _, specs = item.partition("=")
        groups[name] = specs.split(",")
        if len(groups[name]) not in (1, len(args.runs)):
            ap.error(f"--against {name}: give 1 or {len(args.runs)} checkpoints")
    for split, path, other in SCENES:
        st = Store(path)
        gt = json.loads(st.coco_path("test_frame0").read_text())
        ours = [scored(r, st, s, other, gt) for s, r in enumerate(args.runs)]
        ap50 = np.array([a for a, _ in ours])
        g = paired_bootstrap([m for _, m in ours], [scored(DET, st, 0, other, gt)[1]])
        line = (f"{split}: AP50 {', '.join(f'{a:.3f}' for a in ap50)} = {ap50.mean():.3f} ± "
                f"{ap50.std():.3f}; over the detector AP50 {interval_text(g['AP50'])} AP "
                f"{interval_text(g['AP'])} AP75 {interval_text(g['AP75'])}")
        for name, specs in groups.items():
            theirs = [scored(specs[s % len(specs)].replace("{s}", str(s)), st, s, other, gt)[1]
                      for s in range(len(args.runs))]
            gain = paired_bootstrap([m for _, m in ours], theirs)["AP50"]
            line += f"; over {name} AP50 {interval_text(gain)}"
        print(line, flush=True)


if __name__ == "__main__":
    main()
