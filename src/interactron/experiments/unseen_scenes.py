"""The shipped checkpoints on scenes nobody trained on, each against the frozen detector on
the same tasks (paired bootstrap), and, on the unseen scenes, the policies' reach.

    python -m interactron.experiments unseen_scenes [--scenes val|holdout|test]
        [--checkpoints checkpoints/cpu] [--runs runs/val]

Every row of the methods table of docs/findings.md: multi-frame, Interactron-Rand,
Interactron (with and without its test-time step), multi-frame + pseudo-labels, TENT and the
view teacher, each ``interactron evaluate --against DIR/detector`` (kept under --runs as
NAME.json and NAME.txt: a kept one is read, not rescored). On val and holdout also the
``policy_reach`` experiment for the two shipped policies.
"""

from __future__ import annotations

from pathlib import Path

from interactron.experiments import policy_reach
from interactron.experiments.flags import out_path, parser, setup
from interactron.experiments.results import Result, new_result, write_result
from interactron.experiments.scenes import SCENES, evaluate_against, scene_store

ROWS = {  # row name -> (checkpoint under --checkpoints, evaluate flags)
    "multi-frame": ("multi-frame", []),
    "interactron-rand": ("interactron-rand", []),
    "interactron": ("interactron", []),
    "interactron-no-adapt": ("interactron", ["--no-adapt"]),
    "multi-frame-pseudo-label": ("multi-frame", ["--method", "multi-frame-pseudo-label"]),
    "tent": ("detector", ["--method", "tent"]),
    "view-teacher": ("detector", ["--method", "view-teacher"]),
}


def measure(scenes: str, checkpoints: Path, runs: Path) -> Result:
    """Every row of :data:`ROWS` evaluated on ``scenes`` against ``checkpoints``/detector on
    the same tasks (each evaluation kept under ``runs``; a kept one is read)."""
    runs.mkdir(parents=True, exist_ok=True)
    store, _ = scene_store(scenes)
    result = new_result("unseen_scenes", [store, str(checkpoints)])
    for name, (checkpoint, flags) in ROWS.items():
        metrics, rows = evaluate_against(checkpoints / checkpoint, scenes,
                                         checkpoints / "detector", runs / f"{name}.json",
                                         *flags, name=name)
        result.rows.extend(rows)
        gain = metrics["against"]["gain"]["AP50"]
        print(f"{name}: AP50 {metrics['AP50']:.3f}, gain {100 * gain['gain']:+.1f} "
              f"[{100 * gain['lo']:+.1f}, {100 * gain['hi']:+.1f}]", flush=True)
    return result


def main(argv: list[str] | None = None) -> None:
    ap = parser("unseen_scenes", __doc__, "out")
    ap.add_argument("--scenes", choices=tuple(SCENES), default="val")
    ap.add_argument("--checkpoints", type=Path, default=Path("checkpoints/cpu"),
                    help="the folder holding detector/ and the methods")
    ap.add_argument("--runs", type=Path, default=None,
                    help="where each evaluation is kept (default: runs/SCENES)")
    args = setup(ap.parse_args(argv))
    runs = args.runs or Path("runs") / args.scenes
    ck = args.checkpoints
    result = measure(args.scenes, ck, runs)
    print(f"wrote {write_result(result, out_path(args, args.scenes))}")
    if args.scenes != "test":
        policy_reach.main(["--store", result.stores[0], "--detector", str(ck / "detector"),
                           "--policy", str(ck / "interactron"), str(ck / "interactron-rand"),
                           "--out", str(runs / "reach.json")])


if __name__ == "__main__":
    main()
