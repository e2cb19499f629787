"""`interactron pretrain`: supervised DETR training on the store's pretraining frames, in the
loop of :func:`interactron.trainer.fit` (a NaN / inf gradient stops it, nothing applied).

Resumable: the batch order and augmentation of step i are functions of (seed, i), and the
last checkpoint holds the optimiser, so a killed run continues exactly where it stopped. One
process at a time trains into a run directory; a run of another config is refused unless the
caller asks to go on with it (``proceed``); a finished run is left as it is.
"""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path
from typing import Any

import torch

from interactron import atomic
from interactron.checkpoint import (
    CheckpointError,
    check_finished_weights,
    load_weights,
    read_checkpoint,
)
from interactron.config import Config, ConfigError, load_config
from interactron.data.datasets import (
    PretrainFrames,
    augment,
    batch_indices,
    collate,
    vocabulary,
)
from interactron.data.store import RUN_SEED, Store, StoreError
from interactron.evaluation import evaluate_single_frame
from interactron.integrity import sealed_json
from interactron.models.detr.criterion import SetCriterion, build_criterion
from interactron.models.detr.detector import Detector
from interactron.trainer import Run, check_run, fit, owned


def lr_factor(step: int, cfg: Config) -> float:
    """Linear warm-up, then cosine decay to 1 % of the peak."""
    p = cfg.pretrain
    if step < p.warmup:
        return (step + 1) / p.warmup
    t = (step - p.warmup) / max(1, p.iterations - p.warmup)
    return 0.01 + 0.99 * 0.5 * (1 + math.cos(math.pi * min(1.0, t)))


def pretrain(cfg: Config, store_root: str | Path | None = None, out: str | Path | None = None,
             max_minutes: float | None = None, progress: bool = True,
             extra_store: str | Path | None = None, init: str | Path | None = None,
             proceed: bool = False) -> dict[str, Any]:
    """Train (or resume training) the detector; returns its final evaluation (on the store's
    test tasks), or ``{'stopped_at_step': N}`` when ``max_minutes`` stopped it first.
    ``extra_store`` adds another store's pretraining frames (e.g. another domain); ``init``
    starts from that detector checkpoint instead of from scratch."""
    out = Path(out or cfg.pretrain.out)
    if store_root is not None:  # the checkpoint's config names the store it was trained on
        cfg = dataclasses.replace(cfg, store=str(store_root))
    with owned(out):
        return _pretrain(cfg, out, max_minutes, progress, extra_store, init, proceed)


def _pretrain(cfg: Config, out: Path, max_minutes: float | None, progress: bool,
              extra_store: str | Path | None, init: str | Path | None, proceed: bool
              ) -> dict[str, Any]:
    p = cfg.pretrain
    torch.set_num_threads(p.threads)
    _, final = check_run(out, cfg, "detector", proceed)
    if final is not None:  # finished before, with this config: nothing to do
        check_finished_weights(out)  # the metrics reported are those of whole weights
        return final
    store = Store(cfg.store, expect=cfg.to_dict(), ignore=RUN_SEED)
    torch.manual_seed(cfg.seed)
    model = Detector(cfg.detector, len(store.categories), store.image_size)
    criterion = build_criterion(cfg.detector, len(store.categories))
    if init is not None:
        weights, _, init_meta = read_checkpoint(init)
        if init_meta["categories"] != store.categories:
            raise CheckpointError(f"{init} was trained on other categories than {store.root}")
        load_weights(model, weights, str(init))
    backbone = [q for n, q in model.named_parameters() if n.startswith("backbone.")]
    rest = [q for n, q in model.named_parameters() if not n.startswith("backbone.")]
    opt = torch.optim.AdamW([{"params": backbone, "lr": p.lr_backbone},
                             {"params": rest, "lr": p.lr}], weight_decay=p.weight_decay,
                            fused=True)
    data: torch.utils.data.Dataset = PretrainFrames(store)
    if extra_store is not None:
        extra = Store(extra_store)
        if extra.categories != store.categories or extra.image_size != store.image_size:
            raise StoreError(f"{extra_store} has other categories or image size than {store.root}")
        data = torch.utils.data.ConcatDataset([data, PretrainFrames(extra)])
    meta = {"categories": store.categories, "image_size": store.image_size,
            "total_steps": p.iterations}
    if p.mixture:
        data, meta["vocabulary"] = mixed(cfg, store, data)
    if p.batch_size > len(data):  # a batch would repeat frames to fill itself
        raise ConfigError(f"pretrain.batch_size ({p.batch_size}) is more than the {len(data)} "
                          f"pretraining frames of {store.root}"
                          f"{' and its mixture' if p.mixture else ''}; lower it")
    run = Run(out, model, opt, cfg, meta, p.iterations, "pretrain", progress, proceed=proceed)
    model.train()
    stage = Pretraining(run, model, criterion, data, store)
    finished = fit(run, stage, max_minutes=max_minutes)
    if finished and not stage.last_eval:  # resumed after the last step's checkpoint
        stage.evaluate()
    run.checkpoint({"finished": finished})
    if finished:
        atomic.write_bytes(out / "test_metrics.json", sealed_json(stage.last_eval))
    run.close()
    return stage.last_eval if finished else {"stopped_at_step": run.step}


def mixture_worlds(cfg: Config) -> list[Config]:
    """The configs of ``pretrain.mixture``, each with its store beside ``cfg.store`` (as the
    stores of one data folder lie: data/cpu, data/mixed_alt, ...), where collect puts it."""
    worlds = [load_config(path) for path in cfg.pretrain.mixture]
    return [dataclasses.replace(w, store=str(Path(cfg.store).parent / Path(w.store).name))
            for w in worlds]


def mixed(cfg: Config, store: Store, data: torch.utils.data.Dataset
          ) -> tuple[torch.utils.data.Dataset, list[str]]:
    """``data`` with the pretraining frames of every world of ``pretrain.mixture`` (each
    store, beside the task store, checked against its config), all labels in one vocabulary
    whose first ids are the store's categories (:func:`vocabulary`); refused unless
    ``detector.num_classes`` holds it."""
    worlds = mixture_worlds(cfg)
    stores = [Store(w.store, expect=w.to_dict(), ignore=RUN_SEED) for w in worlds]
    for other in stores:
        if other.image_size != store.image_size:
            raise StoreError(f"{other.root} holds {other.image_size} px frames, {store.root} "
                             f"{store.image_size} px: collect it with sim.image_size="
                             f"{store.image_size}")
    names, labels = vocabulary(store.categories, [o.categories for o in stores])
    if cfg.detector.num_classes < len(names):
        raise ConfigError(f"pretrain.mixture's vocabulary has {len(names)} categories; set "
                          f"detector.num_classes: {len(names)} (its head) or more")
    parts = [data, *(PretrainFrames(o, ids) for o, ids in zip(stores, labels, strict=True))]
    return torch.utils.data.ConcatDataset(parts), names


class Pretraining:
    """Supervised DETR training as :func:`~interactron.trainer.fit` runs it: augmented batches
    of (seed, step), the set loss, and after each step the log, checkpoints and evaluation."""

    max_bad_steps = 1  # no inner step here: a NaN / inf gradient means bad data or rates
    remedy = "lower pretrain.lr and pretrain.lr_backbone"

    def __init__(self, run: Run, model: Detector, criterion: SetCriterion,
                 data: torch.utils.data.Dataset, store: Store) -> None:
        self.run, self.model, self.criterion, self.data, self.store = (
            run, model, criterion, data, store)
        self.cfg, self.grad_clip = run.cfg, run.cfg.pretrain.grad_clip
        self.clip_groups = {"detector": list(model.parameters())}  # one clip over all
        self.last_eval: dict[str, Any] = {}

    def lr_factor(self, step: int) -> float:
        """Warm-up, then cosine decay (:func:`lr_factor`)."""
        return lr_factor(step, self.cfg)

    def batch(self, step: int) -> tuple[torch.Tensor, list[dict[str, torch.Tensor]]]:
        """The frames of (seed, step), augmented with a generator of (seed, step)."""
        p = self.cfg.pretrain
        items = [self.data[i] for i in batch_indices(step, p.batch_size, len(self.data),
                                                     self.cfg.seed)]
        images, targets = collate(items)
        gen = torch.Generator().manual_seed(self.cfg.seed * 7919 + step)
        return augment(images, targets, gen, p.hflip, p.scale_jitter, p.colour_jitter)

    def backward(self, batch: tuple[torch.Tensor, list[dict[str, torch.Tensor]]], step: int
                 ) -> dict[str, Any]:
        """The DETR set loss's gradients; its value and main terms, for the log."""
        x, targets = batch
        loss, parts = self.criterion(self.model(self.model.normalize(x)), targets)
        loss.backward()
        return {"loss": loss.detach(),
                **{f"loss_{k}": v for k, v in parts.items() if "_" not in k}}

    def after_step(self, step: int, logs: dict[str, Any], norms: dict[str, float]) -> None:
        """The log, checkpoints and the test evaluation of the curve (and of the last step)."""
        p, run = self.cfg.pretrain, self.run
        if step % p.log_every == 0 or step == 1:
            loss = float(logs["loss"])
            run.bar.set_postfix(loss=f"{loss:.3f}")
            run.record({"step": step, "minutes": run.minutes(), "loss": loss,
                        "grad_norm": norms["detector"], "lr": run.opt.param_groups[1]["lr"],
                        **{k: float(v) for k, v in logs.items() if k != "loss"}})
        if step % p.checkpoint_every == 0:
            run.checkpoint({"finished": False})
        if step % p.eval_every == 0 or step == p.iterations:
            self.evaluate()
            run.record({"step": step, "minutes": run.minutes(),
                        **{f"test_{k}": v for k, v in self.last_eval.items() if k != "per_class"}})

    def evaluate(self) -> None:
        """The detector's test metrics, kept as :attr:`last_eval`."""
        self.last_eval = evaluate_single_frame(self.model, self.store, "test")
