"""The levers table of the findings page, made from its result (docs/results/levers/).

    python -m interactron.experiments levers [--result docs/results/levers/levers.json]
        [--write docs/findings.md]

Each lever is one row: its AP50 and AP50 gain over the frozen detector (points, with the
paired-bootstrap 95 % interval over tasks) on the validation, held-out and test scenes, and
the commit it was measured at. A gain whose interval is clear of 0 is bold. ``--write``
replaces the table between the page's two markers with the one made now; a test checks that
the page holds what this makes.
"""

from __future__ import annotations

from pathlib import Path

from interactron.experiments.flags import parser, setup
from interactron.experiments.pages import between, print_or_write, signed
from interactron.experiments.results import RESULTS, Result, read_result

LEVERS = RESULTS / "levers" / "levers.json"
SETS = {"val": "validation", "holdout": "held out", "test": "test split"}
BEGIN = "<!-- levers table: python -m interactron.experiments levers --write docs/findings.md -->"
END = "<!-- end of the levers table -->"


def cell(ap50: dict, gain: dict) -> str:
    """'0.696, +0.3 [−0.3, +1.0]' (the AP50 with its seed std where there are seeds)."""
    std = f" ± {ap50['std']:.3f}" if "std" in ap50 else ""
    text = f"{signed(gain['value'])} [{signed(gain['ci_low'])}, {signed(gain['ci_high'])}]"
    clear = gain["ci_low"] > 0 or gain["ci_high"] < 0
    return f"{ap50['value']:.3f}{std}, " + (f"**{text}**" if clear else text)


def table(result: Result) -> str:
    """The markdown table of every lever of ``result``, in its order."""
    by: dict[str, dict[tuple[str, str], dict]] = {}
    for r in result.rows:
        by.setdefault(r["name"], {})[r["set"], r["metric"]] = r
    lines = ["| Interactron-Rand, seed 0 unless named | " + " | ".join(
                 f"{v}: AP50, gain" for v in SETS.values()) + " | measured at |",
             "|---|" + "---|" * len(SETS) + "---|"]
    for name, cells in by.items():
        commit = next(iter(cells.values())).get("commit", result.commit)
        lines.append(f"| {name} | " + " | ".join(
            cell(cells[s, "AP50"], cells[s, "AP50 gain"]) for s in SETS) + f" | {commit} |")
    return "\n".join(lines) + "\n"


def page_table(page: str) -> str:
    """The levers table of ``page`` (refused when a marker is missing)."""
    return between(page, BEGIN, END)


def main(argv: list[str] | None = None) -> None:
    ap = parser("levers", __doc__)
    ap.add_argument("--result", type=Path, default=LEVERS)
    ap.add_argument("--write", type=Path, default=None, metavar="PAGE",
                    help="replace the levers table of PAGE (e.g. docs/findings.md)")
    args = setup(ap.parse_args(argv))
    print_or_write(ap, args.write, BEGIN, END, lambda: table(read_result(args.result)))


if __name__ == "__main__":
    main()
