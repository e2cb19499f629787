"""The figure of view_ceiling's results: what each mapping of the views is worth, per store.

    python -m interactron.experiments view_ceiling_figure [--dir docs/results/view-ceiling]
        [--out docs/results/view-ceiling/ceiling.png]

Reads ``val.json``, ``holdout.json`` and ``test.json`` (written by ``view_ceiling --out``)
and draws, for each mapping, its AP50 gain over the frozen detector with the paired-bootstrap
95 % interval: rescored (marked pairs +2 logits) and through the view teacher's step (lr
0.003), from the perfect mapping (labels) down to the label-free ones.
"""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
from matplotlib.figure import Figure

from interactron.experiments.flags import parser
from interactron.experiments.results import RESULTS, Row, read_result

STORES = {"val": "validation (120–139)", "holdout": "held out (140–159)",
          "test": "test split (100–119)"}
MAPPINGS = {  # label in the figure: the ``views`` field of view_ceiling's rows
    "perfect mapping (labels), whole tree": "whole tree",
    "perfect mapping (labels),\nrandom trajectory": "random trajectory",
    "perfect association, own classes,\nwhole tree": ("perfect association, own classes "
                                                     "(score >= 0.5), whole tree"),
    "perfect association, own classes,\nbest trajectory": ("perfect association, own "
                                                          "classes (score >= 0.5), best "
                                                          "trajectory"),
    "perfect association, own classes,\nrandom trajectory": ("perfect association, own "
                                                            "classes (score >= 0.5)"),
    "geometric, depth sensor": "geometric mapping, depth ±30%",
    "geometric (poses)": "geometric mapping",
}
USES = {"rescore": "rescore: marked pairs +2 logits",
        "one step (lr 0.003)": "step: view-teacher loss on the marks, lr 0.003"}


def gains(rows: list[Row], views: str, use: str) -> tuple[float, float, float]:
    """(gain, lo, hi) in AP50 points of the row of ``views`` and ``use``."""
    row = next(r for r in rows if r.get("views") == views and r.get("use") == use
               and r["metric"] == "AP50 gain")
    return row["value"], row["ci_low"], row["ci_high"]


def draw(runs: dict[str, list[Row]]) -> Figure:
    """The figure of the rows of each store of :data:`STORES` (name -> its result's rows)."""
    fig, axes = plt.subplots(1, len(USES), figsize=(11, 5.2), sharey=True)
    height = 0.8 / len(STORES)
    for ax, (title, use) in zip(axes, USES.items(), strict=True):
        for s, (name, label) in enumerate(STORES.items()):
            for m, views in enumerate(MAPPINGS.values()):
                g, lo, hi = gains(runs[name], views, use)
                y = m + (s - 1) * height
                ax.barh(y, g, height, color=f"C{s}", label=label if m == 0 else None)
                ax.errorbar(g, y, xerr=[[g - lo], [hi - g]], color="k", lw=0.8, capsize=2)
        ax.axvline(0, color="k", lw=0.6)
        ax.axvline(5, color="grey", lw=0.8, ls="--")
        ax.set_title(title)
        ax.set_xlabel("AP50 gain over the frozen detector (points, 95 % CI)")
    axes[0].set_yticks(range(len(MAPPINGS)), list(MAPPINGS))
    axes[0].invert_yaxis()
    axes[0].legend(loc="lower right", fontsize=8)
    axes[-1].text(5.1, len(MAPPINGS) - 0.6, "goal 1: +5", color="grey", fontsize=8)
    fig.suptitle("What the frozen detector's own detections in the other views are worth")
    fig.tight_layout()
    return fig


def main(argv: list[str] | None = None) -> None:
    ap = parser("view_ceiling_figure", __doc__)
    ap.add_argument("--dir", type=Path, default=RESULTS / "view-ceiling")
    ap.add_argument("--out", type=Path, default=None, help="default: DIR/ceiling.png")
    args = ap.parse_args(argv)
    runs = {}
    for name in STORES:
        path = args.dir / f"{name}.json"
        if not path.is_file():
            ap.error(f"{path} is missing; write it with `python -m interactron.experiments "
                     f"view_ceiling --depth-sensor 0.3 --out {path}` (and the matching --store)")
        runs[name] = read_result(path).rows
    out = args.out or args.dir / "ceiling.png"
    draw(runs).savefig(out, dpi=120)
    print(f"wrote {out}")


if __name__ == "__main__":
    main()
