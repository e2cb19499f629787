"""Train one method of the CPU preset with some options, then score it against the frozen
detector on the validation, held-out and test scenes: one row of the levers table.

    python -m interactron.experiments lever OUT METHOD [KEY=VALUE ...]
    e.g. python -m interactron.experiments lever runs/curve/mf-s25 multi-frame \\
        train.scenes=25 train.epochs=24

Trains from the shipped detector (``interactron train -c configs/cpu.yaml --method METHOD
--set train.detector=checkpoints/cpu/detector --set KEY=VALUE ...``) into OUT (a finished run
is kept, so a rerun only scores), logging to OUT.log, then runs ``interactron evaluate
--against`` the frozen detector on each set of scenes (OUT.val, OUT.holdout, OUT.test: .json
and .txt); the validation and held-out stores are collected first if missing (about 5
minutes each). The result holds each set's AP50 and its gains over the detector.
"""

from __future__ import annotations

from pathlib import Path

from interactron.experiments.flags import DETECTOR, out_path, parser, setup
from interactron.experiments.results import Result, new_result, write_result
from interactron.experiments.scenes import SCENES, cli, evaluate_against


def measure(out: Path, method: str, options: list[str], config: str = "configs/cpu.yaml",
            detector: str = DETECTOR, against: str = DETECTOR, experiment: str = "lever"
            ) -> Result:
    """Train ``method`` with ``options`` into ``out`` (unless finished) and score it against
    ``against`` on every set of scenes; the gains are printed and returned as a result (of
    ``experiment``, the command that asked)."""
    out.parent.mkdir(parents=True, exist_ok=True)
    if not (out / "test_metrics.json").is_file():
        sets = [f"train.detector={detector}", *options]
        cli("train", "-c", config, "--method", method, "--out", str(out),
            *[x for kv in sets for x in ("--set", kv)], log=out.with_name(out.name + ".log"))
    result = new_result(experiment, [store for store, _ in SCENES.values()], method=method,
                        options=options, run=str(out), against=against)
    for scenes in SCENES:
        metrics, rows = evaluate_against(out, scenes, against,
                                         out.with_name(f"{out.name}.{scenes}.json"))
        result.rows.extend(rows)
        gain = metrics["against"]["gain"]
        print(f"{scenes}: " + "; ".join(
            f"{k} {100 * gain[k]['gain']:+.1f} [{100 * gain[k]['lo']:+.1f}, "
            f"{100 * gain[k]['hi']:+.1f}]" for k in ("AP", "AP50", "AP75")), flush=True)
    return result


def main(argv: list[str] | None = None) -> None:
    ap = parser("lever", __doc__, "config", "detector", "out")
    ap.add_argument("run", type=Path, metavar="OUT", help="the run's folder")
    ap.add_argument("method", metavar="METHOD", help="e.g. interactron-rand")
    ap.add_argument("options", nargs="*", metavar="KEY=VALUE", help="--set options")
    args = setup(ap.parse_args(argv))
    result = measure(args.run, args.method, args.options, args.config, args.detector)
    print(f"wrote {write_result(result, out_path(args, args.run))}")


if __name__ == "__main__":
    main()
