"""The multi-view marks of interactron.experiments.views: the depth sensor replayed from a
store, the depth band it gives each box, the association through instance ids; and the figure
of view_ceiling's results."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch

from interactron.data.store import Store
from interactron.experiments import view_ceiling_figure as fig
from interactron.experiments.results import Result, row, write_result
from interactron.experiments.views import (
    DEPTHS,
    associated_marks,
    depth_allowed,
    replayer,
    sensed_depth,
)
from interactron.models.detr.box_ops import xyxy_to_cxcywh


def test_a_box_reads_the_depth_of_what_covers_most_of_it() -> None:
    depth = np.full((10, 10), 4.0, dtype=np.float32)
    depth[2:8, 2:8] = 1.5  # an object in front of a wall
    boxes = torch.tensor([[2.0, 2.0, 8.0, 8.0], [0.0, 0.0, 10.0, 10.0], [8.0, 8.0, 10.0, 10.0]])
    sensed = sensed_depth(depth, boxes, 30.0)
    assert sensed.tolist() == [1.5, 1.5, 4.0]  # 36 % of the whole frame is the object
    allowed = depth_allowed(np.array([1.5, 50.0]), 0.2)
    near = DEPTHS[allowed[0].numpy()]
    assert (near >= 1.5 / 1.2 - 1e-9).all() and (near <= 1.5 * 1.2 + 1e-9).all() and len(near) > 1
    assert allowed[1].sum() == 1 and bool(allowed[1, -1])  # beyond the grid: its nearest depth


def test_the_replayed_depth_belongs_to_the_stored_frame(smoke_store: Path) -> None:
    store = Store(smoke_store)
    depth_of = replayer(store)
    rec = store.task("test", 0)
    depth = depth_of(rec)
    assert depth.shape == (store.image_size, store.image_size) and (depth > 0).all()
    wrong = type(rec)(rec.file, rec.transitions, rec.success, rec.poses, rec.depth,
                      {**rec.attrs, "episode": int(rec.attrs["episode"]) + 1})
    with pytest.raises(RuntimeError, match="replay"):
        depth_of(wrong)  # another episode: its objects stand elsewhere


def test_perfect_association_marks_frame_0_with_the_detections_own_classes(smoke_store: Path
                                                                           ) -> None:
    """Perfect detections in every view (each stored box, its class): each frame-0 object seen
    again is marked with its class; the same detections called another class mark that one."""
    store = Store(smoke_store)
    rec = store.task("test", 0)
    states = [0, *[int(s) for s in rec.transitions[0]]]
    size, n_classes, queries = store.image_size, len(store.categories), 16
    probs, boxes = torch.zeros(len(states), queries, n_classes), torch.zeros(len(states),
                                                                            queries, 4)
    for k, s in enumerate(states):
        truth, cats, _, _ = rec.file.truth(s)
        boxes[k, :len(cats)] = xyxy_to_cxcywh(torch.as_tensor(truth, dtype=torch.float32) / size)
        boxes[k, len(cats):] = torch.tensor([0.5, 0.5, 0.01, 0.01])
        probs[k, torch.arange(len(cats)), torch.as_tensor(cats)] = 1.0
    _, cats0, ids0, _ = rec.file.truth(0)
    again = {int(i) for s in states[1:] for i in rec.file.truth(s)[2]}
    expect = torch.zeros(queries, n_classes)
    for j, (c, i) in enumerate(zip(cats0, ids0, strict=True)):
        if int(i) in again:
            expect[j, int(c)] = 1.0
    assert expect.sum() >= 1, "the smoke task shows some frame-0 object again"
    assert torch.equal(associated_marks(probs, boxes, rec, states, boxes[0], 0.5, size), expect)
    shifted = probs.clone()
    shifted[1:] = probs[1:].roll(1, dims=-1)  # the later views call every object the next class
    assert torch.equal(associated_marks(shifted, boxes, rec, states, boxes[0], 0.5, size),
                       expect.roll(1, dims=-1))


def test_the_figure_draws_every_mapping_and_names_a_missing_output(tmp_path: Path) -> None:
    rows = [row(f"{v}: {u}", "val", "AP50 gain", 1.0 * i, (0.0, 2.0 * i), views=v, use=u)
            for i, v in enumerate(fig.MAPPINGS.values()) for u in fig.USES.values()]
    result = Result("view_ceiling", [], "abc1234", None, ["data/cpu_val"], rows)
    for name in list(fig.STORES)[:-1]:
        write_result(result, tmp_path / f"{name}.json")
    command = [sys.executable, "-m", "interactron.experiments", "view_ceiling_figure", "--dir",
               str(tmp_path)]
    res = subprocess.run(command, capture_output=True, text=True)
    assert res.returncode == 2 and "test.json is missing" in res.stderr
    assert "view_ceiling --depth-sensor 0.3 --out" in res.stderr
    write_result(result, tmp_path / "test.json")
    res = subprocess.run(command, capture_output=True, text=True)
    assert res.returncode == 0, res.stderr
    assert (tmp_path / "ceiling.png").stat().st_size > 10_000
    assert fig.gains(rows, rows[2]["views"], rows[2]["use"]) == (1.0, 0.0, 2.0)
