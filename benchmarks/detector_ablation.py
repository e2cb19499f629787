"""What each DETR convergence remedy buys on our scenes, at a short equal budget.

Trains the detector once per variant (each adding one switch to the one before, from plain
DETR to the CPU preset) for the same number of steps and prints test frame-0 AP50 / AP.

    python benchmarks/detector_ablation.py [--steps 1200] [--out runs/ablation]
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

from interactron.config import load_config
from interactron.pretrain import pretrain

PLAIN = ["detector.focal=false", "detector.anchor_queries=false", "detector.box_refine=false",
         "detector.encoder_loss=false", "detector.two_stage=false", "detector.aux_loss=false",
         "detector.cost_class=1.0"]
VARIANTS = [
    ("plain DETR (softmax + no-object, learned queries)", PLAIN),
    ("+ auxiliary decoder losses", [*PLAIN[:-2], "detector.cost_class=1.0"]),
    ("+ sigmoid focal, 4-D anchor queries, box refinement",
     ["detector.encoder_loss=false", "detector.two_stage=false"]),
    ("+ dense Hungarian loss on encoder tokens", ["detector.two_stage=false"]),
    ("+ two-stage query selection (the CPU preset)", []),
]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--config", default=str(Path(__file__).parents[1] / "configs" / "cpu.yaml"))
    ap.add_argument("--steps", type=int, default=1200)
    ap.add_argument("--out", default="runs/ablation")
    args = ap.parse_args()
    rows = []
    for k, (name, overrides) in enumerate(VARIANTS):
        cfg = load_config(args.config, [*overrides, f"pretrain.iterations={args.steps}",
                                        f"pretrain.eval_every={args.steps}",
                                        "pretrain.warmup=100"])
        t = time.perf_counter()
        metrics = pretrain(cfg, out=Path(args.out) / f"variant{k}", progress=False)
        minutes = (time.perf_counter() - t) / 60
        rows.append({"variant": name, "AP50": metrics["AP50"], "AP": metrics["AP"],
                     "minutes": minutes})
        print(f"| {name} | {metrics['AP50']:.3f} | {metrics['AP']:.3f} | {minutes:.1f} |",
              flush=True)
    Path(args.out).mkdir(parents=True, exist_ok=True)
    (Path(args.out) / "ablation.json").write_text(json.dumps(rows, indent=1))


if __name__ == "__main__":
    main()
