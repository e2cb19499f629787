"""The misses experiment: its pure counting on hand-built ledgers (a miss shown 2× larger, no
longer truncated or occluded, each category), and on the smoke store the categories add up to
the misses and the funnel narrows."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np

from interactron.experiments.misses import (
    CATEGORIES,
    FUNNEL,
    VIEWS,
    Ledger,
    categories,
    task_counts,
)

SIZE = 128
FULL = np.ones(3)  # every category's unoccluded fill: a box full of visible pixels


def toy(areas: list[list[float]], boxes: list[list[list[float]]], missed: list[bool],
        random: list[int], seen: bool = True, near: bool = True) -> Ledger:
    """A ledger of len(missed) objects (category 0) over len(areas) states, each present
    where its area is above 0."""
    a = np.array(areas, float)
    j = a.shape[1]
    return Ledger(np.array(missed), np.zeros(j, int), a > 0, np.array(boxes, float), a,
                  np.full(a.shape, seen), np.full(j, near), np.zeros(j, bool), random)


def box(x: float, y: float, w: float, h: float) -> list[float]:
    return [x, y, x + w, y + h]


def test_a_miss_shown_twice_as_large_in_a_later_view_is_better_shown() -> None:
    # object 0: missed, 10x10 px full at frame 0, 20x10 in state 1, absent in state 2;
    # object 1: detected, also shown larger (not a miss: never counted)
    boxes = [[box(40, 40, 10, 10), box(60, 60, 10, 10)],
             [box(40, 40, 20, 10), box(60, 60, 20, 20)],
             [box(0, 0, 0, 0), box(60, 60, 20, 20)]]
    tree = task_counts(toy([[100, 100], [200, 400], [0, 400]], boxes, [True, False], [0, 1]),
                       FULL, SIZE)
    assert tree["misses"] == 1
    for step in FUNNEL:
        assert tree[f"{step}, random trajectory"] == 1 and tree[f"{step}, whole tree"] == 1
    # the random trajectory only visits state 2, where the object is absent
    off = task_counts(toy([[100, 100], [200, 400], [0, 400]], boxes, [True, False], [0, 2]),
                      FULL, SIZE)
    assert off["better shown, random trajectory"] == 0 and off["better shown, whole tree"] == 1
    # 1.4x larger (same box, not truncated, not occluded) is not better shown
    near = task_counts(toy([[100, 100], [140, 400], [0, 400]],
                           [boxes[0], [box(40, 40, 14, 10), boxes[1][1]], boxes[2]],
                           [True, False], [0, 1]), FULL, SIZE)
    assert near["better shown, whole tree"] == 0


def test_a_view_counts_as_better_where_it_ends_truncation_or_occlusion() -> None:
    # frame 0 cuts the box at the left border; state 1 shows it whole at the same size
    cut = toy([[100], [100]], [[box(0, 40, 10, 10)], [box(50, 40, 10, 10)]], [True], [0, 1])
    assert task_counts(cut, FULL, SIZE)["better shown, whole tree"] == 1
    # frame 0: 40 visible pixels in a 10x10 box (visible fraction 0.4);
    # state 1: 55 in 8x7, almost full but under 1.5x the pixels
    hidden = toy([[40], [55]], [[box(40, 40, 10, 10)], [box(40, 40, 8, 7)]], [True], [0, 1])
    assert task_counts(hidden, FULL, SIZE)["better shown, whole tree"] == 1
    # the funnel: detected only where shown better, liftable only with a frame-0 query near it
    unseen = task_counts(toy([[40], [55]], [[box(40, 40, 10, 10)], [box(40, 40, 8, 7)]],
                             [True], [0, 1], seen=False), FULL, SIZE)
    assert unseen["better shown, whole tree"] == 1 and unseen["detected in a view, whole tree"] == 0
    far = task_counts(toy([[40], [55]], [[box(40, 40, 10, 10)], [box(40, 40, 8, 7)]],
                          [True], [0, 1], near=False), FULL, SIZE)
    assert far["detected in a view, whole tree"] == 1 and far["liftable query, whole tree"] == 0
    # detected only in state 2, which shows it as frame 0 does: not detected in a better view
    elsewhere = toy([[40], [55], [40]], [[box(40, 40, 10, 10)], [box(40, 40, 8, 7)],
                                         [box(40, 40, 10, 10)]], [True], [0, 1, 2])
    elsewhere.seen[:] = [[False], [False], [True]]
    counts = task_counts(elsewhere, FULL, SIZE)
    assert counts["better shown, whole tree"] == 1
    assert counts["detected in a view, whole tree"] == 0


def test_each_miss_gets_the_first_category_that_fits() -> None:
    # small (30 px, also truncated), truncated, occluded, confused, none
    frame0 = [box(0, 0, 6, 5), box(0, 50, 20, 20), box(50, 50, 20, 20), box(90, 90, 20, 20),
              box(20, 90, 20, 20)]
    led = toy([[30, 400, 100, 400, 400]], [frame0], [True] * 5, [0])
    led.confused[3] = True
    assert [CATEGORIES[k] for k in categories(led, FULL, SIZE)] == list(CATEGORIES)
    counts = task_counts(led, FULL, SIZE)
    assert [counts[c] for c in CATEGORIES] == [1, 1, 1, 1, 1]


def test_on_the_smoke_store_the_categories_add_up_and_the_funnel_narrows(
        smoke_store: Path, smoke_detector: Path, tmp_path: Path) -> None:
    out = tmp_path / "misses.json"
    res = subprocess.run([sys.executable, "-m", "interactron.experiments", "misses", "--store",
                          str(smoke_store), "--detector", str(smoke_detector), "--out", str(out)],
                         capture_output=True, text=True, timeout=600)
    assert res.returncode == 0, res.stderr[-2000:]
    count = {r["name"]: r["value"] for r in json.loads(out.read_text())["rows"]
             if r["metric"] == "count"}
    assert count["misses"] > 0, "a detector pretrained a few steps misses objects"
    assert sum(count[c] for c in CATEGORIES) == count["misses"]
    for views in VIEWS:
        steps = [count["misses"], *(count[f"{s}, {views}"] for s in FUNNEL)]
        assert steps == sorted(steps, reverse=True), (views, steps)
    for step in FUNNEL:
        assert count[f"{step}, whole tree"] >= count[f"{step}, random trajectory"]
    assert out.with_suffix(".png").stat().st_size > 0
    assert "liftable query, whole tree" in res.stdout


def test_the_ledger_table_has_a_row_a_world_with_each_share_of_its_misses(tmp_path: Path
                                                                          ) -> None:
    from interactron.experiments.misses import LEDGER_COLUMNS, ledger_table
    from interactron.experiments.results import new_result, row, write_result

    paths = []
    for name, misses in (("world_a", 40), ("world_b", 8)):
        rows = [row("misses", name, "count", misses)]
        for k, column in enumerate(LEDGER_COLUMNS[1:]):
            rows.append(row(column, name, "share of misses", k / 100))
        paths.append(write_result(new_result("misses", [f"/data/{name}"], rows=rows),
                                  tmp_path / f"{name}.json"))
    lines = ledger_table(paths).splitlines()
    assert len(lines) == 4 and lines[0].count("|") == len(LEDGER_COLUMNS) + 2
    assert lines[2].startswith("| world_a | 40 | 0 % | 1 % |")
    assert lines[3].startswith("| world_b | 8 | 0 % |")
    assert lines[3].endswith(f" {len(LEDGER_COLUMNS) - 2} % |")
