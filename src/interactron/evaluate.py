"""`interactron evaluate`: a checkpoint's COCO metrics on frame 0 of every task of a split,
written as JSON, and pictures of its predictions next to the ground truth."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import torch

from interactron import atomic
from interactron.checkpoint import is_finished
from interactron.data.store import Store
from interactron.evaluation import evaluate_method, open_checkpoint, trajectory_rng

PICTURES = Path("runs") / "evaluate"  # where pictures go without --out


def evaluate(checkpoint: str | Path, method: str | None = None, adapt: bool = True,
             store: str | Path | None = None, split: str = "test", seed: int | None = None,
             out: str | Path | None = None, pictures: int = 0, threshold: float = 0.5,
             progress: bool = True, other_scenes: bool = False, allow_unfinished: bool = False,
             against: str | Path | None = None, resamples: int = 1000,
             values: dict[str, Any] | None = None, against_method: str | None = None
             ) -> tuple[str, dict[str, Any], list[Path]]:
    """Metrics of ``checkpoint`` on ``split`` (``method``: the method it must hold, or a
    test-time baseline to run around it; ``adapt=False``: Interactron without its test-time
    step; ``other_scenes``: ``store`` may hold other scenes' tasks, e.g. the validation
    scenes). Writes ``out`` (JSON) and, with ``pictures``, a sheet of that many tasks'
    predictions at ``threshold`` vs the truth (beside ``out``, else in runs/evaluate/).
    Returns the row's name, the metrics and the files written. The checkpoint of an
    unfinished run is refused unless ``allow_unfinished`` (the metrics then say so).
    ``against``: a second checkpoint scored on the same tasks; the metrics then hold, under
    ``against``, the gain over it with its paired-bootstrap 95 % interval over tasks
    (``against_method``: a test-time baseline run around it, e.g. ``view-teacher``).
    ``values``: test-time values to use instead of the checkpoint's, by section (``adapt``,
    e.g. ``alpha``; ``options``, e.g. ``view_prior``)."""
    if out is not None:  # an unusable name (too long, under a file) fails before any work
        atomic.check_writable(Path(out))
    if pictures and out is None:
        PICTURES.mkdir(parents=True, exist_ok=True)
    knobs = {**(values or {})}
    if not adapt:
        knobs["adapt"] = {**knobs.get("adapt", {}), "at_test": False}
    model, st, cache = open_checkpoint(checkpoint, store, split, method, knobs or None,
                                       progress=progress, other_scenes=other_scenes,
                                       allow_unfinished=allow_unfinished)
    name = model.name if adapt else f"{model.name} (no train at test)"
    seed = model.cfg.seed if seed is None else seed
    metrics = evaluate_method(model, cache, st, split, seed, progress=progress,
                              with_results=against is not None)
    if against is not None:
        metrics["against"] = compare(metrics.pop("results"), against, st, split, seed,
                                     progress, other_scenes, resamples, against_method)
    written = []
    if out is not None:
        out = Path(out)
        out.parent.mkdir(parents=True, exist_ok=True)
        unfinished = {} if is_finished(checkpoint) else {"unfinished": True}
        atomic.write_bytes(out, json.dumps({"method": name, "split": split, "seed": seed,
                                            "checkpoint": str(checkpoint), **unfinished,
                                            **(values or {}),  # by section
                                            **metrics}, indent=1).encode())
        written.append(out)
    if pictures:
        from interactron.viz import contact_sheet, draw_detections, draw_truth, save_png

        tiles = []
        for i in range(min(pictures, st.num_tasks(split))):
            task = st.task(split, i)
            with torch.no_grad():
                states = model.rollout(cache, i, trajectory_rng(seed, i))
            frames = [task.frame(s) for s in states]
            det = model.detect([f.rgb for f in frames])
            f0 = frames[0]
            tiles += [draw_detections(f0.rgb, det, st.categories, threshold,
                                      f"task {i}: predicted"),
                      draw_truth(f0.rgb, f0.boxes, f0.categories, st.categories,
                                 f"task {i}: ground truth")]
        stem = model.name if adapt else f"{model.name}-no-adapt"
        path = out.with_suffix(".png") if out is not None else PICTURES / f"{stem}_{split}.png"
        written.append(save_png(contact_sheet(tiles, 2, f"{name}: predictions >= {threshold} "
                                              "vs truth"), path))
    return name, metrics, written


def compare(results: list[dict[str, Any]], against: str | Path, store: Store, split: str,
            seed: int, progress: bool, other_scenes: bool, resamples: int,
            as_method: str | None = None) -> dict[str, Any]:
    """The gain of ``results`` over checkpoint ``against`` (or the test-time baseline
    ``as_method`` around it) scored on the same tasks of ``split`` (same policy seed), per
    metric with its paired-bootstrap 95 % interval."""
    from interactron.stats import Matches, paired_bootstrap

    base, _, cache = open_checkpoint(against, store, split, as_method, progress=progress,
                                     other_scenes=other_scenes)
    theirs = evaluate_method(base, cache, store, split, seed, progress=progress,
                             with_results=True)["results"]
    gt = json.loads(store.coco_path(f"{split}_frame0").read_text())
    gains = paired_bootstrap(Matches(gt, results), Matches(gt, theirs), resamples)
    return {"checkpoint": str(against), "method": base.name, "resamples": resamples,
            "gain": gains}
