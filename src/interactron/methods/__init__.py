"""Methods: each a small file behind the interface of :class:`interactron.methods.base.Method`."""

from __future__ import annotations

from pathlib import Path
from typing import Any

from interactron.checkpoint import CheckpointError, article, load_weights, read_checkpoint
from interactron.config import Config, with_values
from interactron.methods.base import Method
from interactron.methods.in_domain import InDomain
from interactron.methods.interactron import Interactron
from interactron.methods.interactron_rand import InteractronRand
from interactron.methods.multi_frame import MultiFrame
from interactron.methods.pseudo_label import PseudoLabel
from interactron.methods.single_frame import SingleFrame
from interactron.methods.tent import Tent
from interactron.methods.view_teacher import ViewTeacher
from interactron.models.detr.criterion import SetCriterion, build_criterion
from interactron.models.detr.detector import Detector

METHODS: dict[str, type[Method]] = {m.name: m for m in (SingleFrame, MultiFrame,
                                                        InteractronRand, Interactron, InDomain)}
TRAINABLE = tuple(name for name, m in METHODS.items() if m.uses_supervisor)  # the paper's
TRAINED = (*TRAINABLE, InDomain.name)  # every method `train` trains: the paper's and the
# in-domain control (issue 49), which a study trains only where its preset asks for it
# test-time baselines: built around a trained checkpoint (``of``), nothing of their own to train
TEST_TIME: dict[str, tuple[type[Method], str]] = {
    Tent.name: (Tent, "single-frame"), PseudoLabel.name: (PseudoLabel, "multi-frame"),
    ViewTeacher.name: (ViewTeacher, "single-frame")}


def build_method(name: str, cfg: Config, detector: Detector, criterion: SetCriterion,
                 frames: int, train_tasks: int = 0) -> Method:
    """The method called ``name`` around ``detector``, for tasks of ``frames`` frames
    (``train_tasks`` sizes the learned policy's trajectory table)."""
    if name not in METHODS and name not in TEST_TIME:
        raise ValueError(f"unknown method '{name}'; choose one of "
                         f"{', '.join([*METHODS, *TEST_TIME])}")
    cls = METHODS[name] if name in METHODS else TEST_TIME[name][0]
    if cls.uses_supervisor:
        return cls(cfg, detector, criterion, frames, train_tasks)  # type: ignore[call-arg]
    return cls(cfg, detector, criterion)


def load_method(directory: str | Path, as_method: str | None = None,
                values: dict[str, dict[str, Any]] | None = None) -> Method:
    """A trained method (or a detector checkpoint as ``single-frame``) ready to ``detect``;
    ``as_method``: a test-time baseline (``tent``, ``multi-frame-pseudo-label``) around it;
    ``values``: values of the test-time sections (``adapt``, ``options``) to use instead of
    the checkpoint's, by section."""
    d = Path(directory)
    weights, cfg, meta = read_checkpoint(d)
    if values:
        cfg = with_values(cfg, values, f"{d} with {values}")
    stored = meta.get("method", "single-frame")
    if stored not in METHODS:
        raise CheckpointError(f"{d}: unknown method '{stored}'")
    name = as_method or stored
    if name in TEST_TIME and TEST_TIME[name][1] != stored:
        raise CheckpointError(f"{d} holds {article(stored)} model; {name} adapts "
                              f"{article(TEST_TIME[name][1])} checkpoint")
    if name not in TEST_TIME and name != stored:
        raise CheckpointError(f"{d} holds {article(stored)} model, not {name}; pass the "
                              f"directory of {article(name)} checkpoint")
    detector = Detector(cfg.detector, len(meta["categories"]), meta["image_size"])
    method = build_method(name, cfg, detector, build_criterion(cfg.detector,
                                                               len(meta["categories"])),
                          meta.get("frames", 1), meta.get("train_tasks", 0))
    load_weights(method if stored in TRAINED else detector, weights,
                 str(d), meta.get("not_shipped", ()))
    method.categories = meta["categories"]
    return method.eval()
