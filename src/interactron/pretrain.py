"""`interactron pretrain`: supervised DETR training on the store's pretraining frames.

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
from interactron.config import Config
from interactron.data.datasets import PretrainFrames, augment, batch_indices, collate
from interactron.data.store import RUN_SEED, Store, StoreError
from interactron.integrity import sealed_json
from interactron.metrics import evaluate_single_frame
from interactron.models.detr.criterion import build_criterion
from interactron.models.detr.detector import Detector
from interactron.trainer import Run, check_run, owned, set_lr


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
    base_lrs = [p.lr_backbone, p.lr]
    data: torch.utils.data.Dataset = PretrainFrames(store)
    if extra_store is not None:
        extra = Store(extra_store)
        if extra.categories != store.categories or extra.image_size != store.image_size:
            raise StoreError(f"{extra_store} has other categories or image size than {store.root}")
        data = torch.utils.data.ConcatDataset([data, PretrainFrames(extra)])
    meta = {"categories": store.categories, "image_size": store.image_size,
            "total_steps": p.iterations}
    run = Run(out, model, opt, cfg, meta, p.iterations, "pretrain", progress, proceed=proceed)
    last_eval: dict[str, Any] = {}
    model.train()
    while run.step < p.iterations and not run.out_of_time(max_minutes):
        step = run.step
        items = [data[i] for i in batch_indices(step, p.batch_size, len(data), cfg.seed)]
        images, targets = collate(items)
        gen = torch.Generator().manual_seed(cfg.seed * 7919 + step)
        x, targets = augment(images, targets, gen, p.hflip, p.scale_jitter, p.colour_jitter)
        set_lr(opt, base_lrs, lr_factor(step, cfg))
        loss, parts = criterion(model(model.normalize(x)), targets)
        opt.zero_grad(set_to_none=True)
        loss.backward()
        gnorm = torch.nn.utils.clip_grad_norm_(model.parameters(), p.grad_clip)
        opt.step()
        step = run.advance()
        if step % p.log_every == 0 or step == 1:
            run.bar.set_postfix(loss=f"{loss.item():.3f}")
            run.record({"step": step, "minutes": run.minutes(), "loss": loss.item(),
                        "grad_norm": float(gnorm), "lr": opt.param_groups[1]["lr"],
                        **{f"loss_{k}": float(v) for k, v in parts.items() if "_" not in k}})
        if step % p.checkpoint_every == 0:
            run.checkpoint({"finished": False})
        if step % p.eval_every == 0 or step == p.iterations:
            last_eval = evaluate_single_frame(model, store, "test")
            run.record({"step": step, "minutes": run.minutes(),
                        **{f"test_{k}": v for k, v in last_eval.items() if k != "per_class"}})
    finished = run.step == p.iterations
    if finished and not last_eval:  # resumed after the last step's checkpoint
        last_eval = evaluate_single_frame(model, store, "test")
    run.checkpoint({"finished": finished})
    if finished:
        atomic.write_bytes(out / "test_metrics.json", sealed_json(last_eval))
    run.close()
    return last_eval if finished else {"stopped_at_step": run.step}
