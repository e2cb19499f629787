"""The "more than 100 scenes" rows: from nothing to their scores, in one command that resumes.

    python -m interactron.experiments more_scenes [ROW ...] [--threads-train 1]
    default rows: mf-200 ir-200 mf-300 ir-300

A row M-K trains method M (mf multi-frame, ir interactron-rand, i interactron) on K scenes
(100 of the preset's world, 100 more of each extra world: data/cpu_more, data/cpu_more2) for
the preset's 6 epochs, from the shipped detector, with the ``lever`` experiment (into
runs/scenes/ROW, scored against the frozen detector), then scores it against the shipped
100-scene run of the same method on the same tasks (runs/scenes/ROW.vs100.{val,holdout,test}).
Suffixes: -prior adds the view teacher's loss to the learned loss (options.view_prior=0.1),
-reach has the learned policy imitate reach instead of IFGA (options.trajectory_cost=reach; i
only), -sN trains with seed N; e.g. ir-300-prior-s1, i-300-reach-prior. Rerun it after a kill
and it goes on where it stopped: collection, feature caches and training resume from their
own checkpoints, a finished step is skipped. Everything is logged to runs/scenes/.

Costs on a 2-core machine (one thread a process): a 1000-task store 15-30 min to collect, its
cache 17-90 min; a -reach row's first run adds ~27 min to score every trajectory (kept beside
the caches: later seeds read it).
"""

from __future__ import annotations

from pathlib import Path

from interactron.experiments import lever
from interactron.experiments.flags import out_path, parser, setup
from interactron.experiments.results import Result, write_result
from interactron.experiments.scenes import SCENES, cli, evaluate_against, scene_store

METHODS = {"mf": "multi-frame", "ir": "interactron-rand", "i": "interactron"}
EXTRAS = {"200": ["data/cpu_more"], "300": ["data/cpu_more", "data/cpu_more2"]}
RUNS = Path("runs/scenes")


def parse(row: str) -> tuple[str, list[str], list[str]]:
    """(method, extra stores, options) of a row M-K[-reach][-prior][-sN]; a row of another
    form is refused with the form."""
    bad = ValueError(f"more_scenes: rows are M-K[-reach][-prior][-sN] with M mf, ir or i and "
                     f"K 200 or 300 (e.g. ir-300-prior-s1), not {row!r}")
    m, _, rest = row.partition("-")
    k, _, rest = rest.partition("-")
    if m not in METHODS or k not in EXTRAS:
        raise bad
    method, options = METHODS[m], []
    for opt in filter(None, rest.split("-")):
        if opt == "prior" and method != "multi-frame":
            options.append("options.view_prior=0.1")
        elif opt == "reach" and method == "interactron":
            options.append("options.trajectory_cost=reach")
        elif opt.startswith("s") and opt[1:].isdigit():
            options.append(f"seed={opt[1:]}")
        else:
            raise bad
    return method, EXTRAS[k], options


def measure(name: str, method: str, extras: list[str], options: list[str], detector: str,
            threads_train: int) -> Result:
    """The row ``name`` (:func:`parse` gives ``method``, ``extras`` and ``options``): its
    stores collected and cached, ``method`` trained on them from ``detector`` (each run with
    ``threads_train`` threads) and scored against the detector and against the shipped
    100-scene run of the same method. Every step resumes or is skipped when done."""
    for e in extras:  # collect resumes; a complete store is checked and kept
        cli("collect", "-c", f"configs/{Path(e).name}.yaml", "--workers", "1",
            log=RUNS / "collect.log")
    stores = f"[{','.join(extras)}]"
    print(f"{name}: caches", flush=True)
    cli("cache", "-c", "configs/cpu.yaml", "--detector", detector, "--set",
        f"train.extra_stores={stores}", log=RUNS / "cache.log")
    for scenes in ("val", "holdout"):
        scene_store(scenes)
        cli("cache", "-c", f"configs/cpu_{scenes}.yaml", "--detector", detector, "--split",
            "test", log=RUNS / "cache.log")
    print(f"{name}: train and score against the frozen detector", flush=True)
    run = RUNS / name
    result = lever.measure(run, method, [f"train.extra_stores={stores}",
                                         f"train.threads={threads_train}", *options],
                           detector=detector, against=detector, experiment="more_scenes")
    print(f"{name}: against the shipped 100-scene run, on the same tasks", flush=True)
    for scenes in SCENES:
        metrics, rows = evaluate_against(run, scenes, f"checkpoints/cpu/{method}",
                                         RUNS / f"{name}.vs100.{scenes}.json")
        result.rows.extend(rows[1:])  # its AP50 is the lever's row already
        gain = metrics["against"]["gain"]["AP50"]
        print(f"{scenes}: AP50 gain {100 * gain['gain']:+.1f} [{100 * gain['lo']:+.1f}, "
              f"{100 * gain['hi']:+.1f}]", flush=True)
    return result


def main(argv: list[str] | None = None) -> None:
    ap = parser("more_scenes", __doc__, "detector", "out")
    ap.add_argument("rows", nargs="*", default=["mf-200", "ir-200", "mf-300", "ir-300"])
    ap.add_argument("--threads-train", type=int, default=1,
                    help="torch threads of each training run (train.threads)")
    args = setup(ap.parse_args(argv))
    try:
        parsed = {row: parse(row) for row in args.rows}  # every row checked before any work
    except ValueError as e:
        ap.error(str(e))
    RUNS.mkdir(parents=True, exist_ok=True)
    for row, (method, extras, options) in parsed.items():
        result = measure(row, method, extras, options, args.detector, args.threads_train)
        print(f"wrote {write_result(result, out_path(args, row))}")


if __name__ == "__main__":
    main()
