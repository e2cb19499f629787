"""The worlds table: every world tried, one row each, with its gate figures.

    python -m interactron.experiments worlds [--write docs/findings.md]

A world's row is its gate result (``python -m interactron.experiments gate``, written under
docs/results/gate/) beside what changed from the shared world. Failed worlds keep their row.
``--write`` replaces the table between the page's two markers; a test checks the page.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from interactron.experiments.flags import parser, setup
from interactron.experiments.gate import TARGETS
from interactron.experiments.pages import print_or_write, signed
from interactron.experiments.results import RESULTS, read_result

BEGIN = "<!-- worlds table: python -m interactron.experiments worlds --write docs/findings.md -->"
END = "<!-- end of the worlds table -->"


@dataclass(frozen=True)
class World:
    """One world tried: its name, its gate result and what changed from the shared world."""

    name: str
    result: str  # under docs/results/gate/
    changed: str


WORLDS = (
    World("shared", "cpu_val.json",
          "today's CPU preset: one look a category, objects drawn alike in every room, "
          "25 categories; the shipped detector (7000 iterations)"),
    World("shared, short pretraining", "w0.json",
          "the same world, detector 3000 iterations like the candidates' (the control for "
          "the shorter pretraining)"),
    World("local", "w1.json",
          "`sim.world: local`: a look per category per scene, room types; 25 categories; "
          "detector 3000 iterations"),
    World("local + 24 twins", "w2.json",
          "local, `sim.twin_pairs: 24` (73 categories); detector 3000 iterations"),
    World("local + 40 twins, larger", "w3.json",
          "local, `sim.twin_pairs: 40` (105 categories), `sim.object_scale: 1.3`; "
          "detector 3000 iterations"),
    World("local, larger", "w4.json",
          "local, `sim.object_scale: 1.5` (25 categories); detector 3000 iterations"),
    World("local, larger, full pretraining", "local.json",
          "the local preset (configs/local.yaml): local, `sim.object_scale: 1.5`; its "
          "7000-iteration detector, the one the study starts from"),
    # the viewpoint candidates: the shared world's validation scenes and its shipped detector
    # (a start offset moves the tasks' starts only, so their pretraining frames are the shared
    # world's; partitions and smaller objects would change those: a screening detector there)
    World("viewpoint: backed off", "viewpoint_back2.json",
          "shared, `collect.start_offset: [back, back]` (configs/viewpoint/back2.yaml): each "
          "task starts 0.5 m behind a view of ≥ 3 objects; the shipped detector"),
    World("viewpoint: turned away", "viewpoint_turn.json",
          "shared, `collect.start_offset: [turn]`: one 30° rotation away from such a view; "
          "the shipped detector"),
    World("viewpoint: backed off and turned", "viewpoint_back_turn.json",
          "shared, `collect.start_offset: [back, turn]`; the shipped detector"),
    World("viewpoint: partitions", "viewpoint_occluders.json",
          "shared, `sim.occluders: 4` half-height partitions a room, unlabelled; the shipped "
          "detector (pretrained without them)"),
    World("viewpoint: small objects", "viewpoint_small.json",
          "shared, `sim.object_scale: 0.6`; the shipped detector (pretrained at full size)"),
)


def cell(r: dict) -> str:
    """A gate row as 'value [lo, hi] ✓/✗'."""
    mark = "✓" if r["passes"] else "✗"
    if r["ci_low"] is None:
        return f"{r['value']:.3f} {mark}"
    return f"{signed(r['value'])} [{signed(r['ci_low'])}, {signed(r['ci_high'])}] {mark}"


def table(root: Path = RESULTS / "gate") -> str:
    """The markdown table of every world in :data:`WORLDS` whose gate result exists."""
    lines = ["| world | what changed | " + " | ".join(
                 f"{name} ({t.text()})" for name, t in TARGETS.items()) + " |",
             "|---|---|" + "---|" * len(TARGETS)]
    for w in WORLDS:
        path = root / w.result
        if not path.is_file():
            continue
        rows = {r["name"]: r for r in read_result(path).rows}
        cells = [cell(rows[name]) if name in rows else "not measured" for name in TARGETS]
        lines.append(f"| {w.name} | {w.changed} | " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def main(argv: list[str] | None = None) -> None:
    ap = parser("worlds", __doc__)
    ap.add_argument("--write", type=Path, default=None, metavar="PAGE",
                    help="replace the worlds table of PAGE (e.g. docs/findings.md)")
    args = setup(ap.parse_args(argv))
    print_or_write(ap, args.write, BEGIN, END, table)


if __name__ == "__main__":
    main()
