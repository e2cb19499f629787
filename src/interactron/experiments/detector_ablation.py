"""What each DETR convergence remedy buys on our scenes, at a short equal budget.

Trains the detector once per variant (each adding one switch to the one before, from plain
DETR to the CPU preset) for the same number of steps and prints test frame-0 AP50 / AP.

    python -m interactron.experiments detector_ablation [--steps 1200] [--runs runs/ablation]
"""

from __future__ import annotations

import time
from pathlib import Path

from interactron.config import load_config
from interactron.experiments.flags import out_path, parser, setup
from interactron.experiments.results import Result, new_result, row, write_result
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


def measure(config: str, steps: int, runs: Path) -> Result:
    """Pretrain each of :data:`VARIANTS` of ``config`` for ``steps`` steps (under ``runs``);
    the result: each one's test AP50 and AP (and the minutes it took)."""
    cfg = load_config(config)
    result = new_result("detector_ablation", [cfg.store], cfg.to_dict(), steps=steps)
    for k, (name, overrides) in enumerate(VARIANTS):
        cfg = load_config(config, [*overrides, f"pretrain.iterations={steps}",
                                   f"pretrain.eval_every={steps}", "pretrain.warmup=100"])
        t = time.perf_counter()
        metrics = pretrain(cfg, out=runs / f"variant{k}", progress=False)
        minutes = (time.perf_counter() - t) / 60
        result.rows.extend(row(name, "test", m, metrics[m], minutes=minutes)
                           for m in ("AP50", "AP"))
        print(f"| {name} | {metrics['AP50']:.3f} | {metrics['AP']:.3f} | {minutes:.1f} |",
              flush=True)
    return result


def main(argv: list[str] | None = None) -> None:
    ap = parser("detector_ablation", __doc__, "config", "out", "threads")
    ap.add_argument("--steps", type=int, default=1200)
    ap.add_argument("--runs", default="runs/ablation", help="where each variant is trained")
    args = setup(ap.parse_args(argv))
    result = measure(args.config, args.steps, Path(args.runs))
    print(f"wrote {write_result(result, out_path(args, 'test'))}")


if __name__ == "__main__":
    main()
