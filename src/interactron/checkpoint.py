"""Checkpoints: weights as safetensors, the config beside them, written atomically.

A checkpoint directory holds ``model.safetensors``, ``config.yaml`` (the full config it was
trained with) and ``meta.json`` (class names, image size, step); trainers add ``state.pt``
(weights, optimiser and progress in one file) for resuming. Files are serialised in memory and
written by Python, so a full disk surfaces as an OSError naming the file (torch's own writer
reports it as an opaque RuntimeError), and the previous file stays whole.
"""

from __future__ import annotations

import dataclasses
import io
import json
from pathlib import Path
from typing import Any

import torch
import yaml
from safetensors.torch import load_file, save

from interactron import atomic
from interactron.config import Config, build, migrate
from interactron.data.store import sha256

SHIPPED = Path(__file__).resolve().parents[2] / "checkpoints"  # {preset}/{detector, method}


class CheckpointError(RuntimeError):
    """A checkpoint that is missing or does not fit the model asked for."""


def article(word: str | None) -> str:
    """``word`` with its indefinite article, for messages: 'a multi-frame', 'an interactron'."""
    return f"{'an' if str(word)[:1].lower() in 'aeiou' else 'a'} {word}"


def save_checkpoint(directory: str | Path, model: torch.nn.Module, cfg: Config,
                    meta: dict[str, Any], state: dict[str, Any] | None = None) -> Path:
    """Write weights, config, meta (and optional trainer state), each atomically."""
    d = Path(directory)
    d.mkdir(parents=True, exist_ok=True)
    tensors = {k: v.detach().contiguous() for k, v in model.state_dict().items()}
    if state is not None:  # first: resuming reads this file alone, so it is self-consistent
        buf = io.BytesIO()
        torch.save(state, buf)
        atomic.write_bytes(d / "state.pt", buf.getvalue())
    write_weights_config_meta(d, tensors, cfg, meta)
    return d


def write_weights_config_meta(d: Path, tensors: dict[str, torch.Tensor], cfg: Config,
                              meta: dict[str, Any]) -> None:
    """The three files every checkpoint directory holds, each written atomically."""
    atomic.write_bytes(d / "model.safetensors", save(tensors))
    for name, text in (("config.yaml", yaml.safe_dump(cfg.to_dict(), sort_keys=False)),
                       ("meta.json", json.dumps(meta, indent=1))):
        atomic.write_bytes(d / name, text.encode())


def read_checkpoint(directory: str | Path) -> tuple[dict[str, torch.Tensor], Config, dict]:
    """(weights, config, meta) of a checkpoint directory; an exported one is completed from
    the detector it names (``meta['base']``) and cast back to float32."""
    d = Path(directory)
    if not (d / "model.safetensors").is_file():
        raise CheckpointError(f"no checkpoint in {d}; train one first (or pass its directory)")
    source = str(d / "config.yaml")  # written by any version: moved keys are read anew
    cfg = build(Config, migrate(yaml.safe_load((d / "config.yaml").read_text()), source), source)
    meta = json.loads((d / "meta.json").read_text())
    weights = load_file(str(d / "model.safetensors"))
    if meta.get("half"):
        weights = {k: v.float() if v.dtype == torch.float16 else v for k, v in weights.items()}
    if "base" in meta:
        base = d / meta["base"]
        if not (base / "model.safetensors").is_file():
            raise CheckpointError(f"{d} is exported against the detector {base}, which is "
                                  "missing; keep the two directories side by side")
        if sha256(base / "model.safetensors") != meta["base_sha256"]:
            raise CheckpointError(f"{d} was exported against another detector than {base}; "
                                  "export it again")
        full = {f"detector.{k}": v for k, v in load_file(str(base / "model.safetensors")).items()}
        weights = {**full, **weights}
    return weights, cfg, meta


def is_shipped(directory: str | Path) -> bool:
    """Whether ``directory`` is one of the checkpoints shipped with the code (never written)."""
    return SHIPPED in Path(directory).resolve().parents


def detector_of(directory: str | Path) -> Path:
    """The pretrained detector a checkpoint builds on (its frozen backbone + encoder): the
    checkpoint itself for a detector, the detector an exported copy names beside it, else the
    ``train.detector`` of its config."""
    d = Path(directory)
    meta = json.loads((d / "meta.json").read_text())
    if "method" not in meta:
        return d
    if "base" in meta:
        return d / meta["base"]
    return Path(yaml.safe_load((d / "config.yaml").read_text())["train"]["detector"])


NOT_SHIPPED = ("cost_table",)  # training state only (the exploration table), not for inference


def export_checkpoint(src: str | Path, dst: str | Path, base: str | Path | None = None,
                      half: bool = True) -> Path:
    """A compact copy of a checkpoint for shipping: without the training state, the detector
    weights it shares with ``base`` (an exported detector) left out, floats in float16."""
    import os

    weights, cfg, meta = read_checkpoint(src)
    out, meta = Path(dst), {k: v for k, v in meta.items() if k != "detector_sha256"}
    keep = {k: v for k, v in weights.items() if k.split(".")[-1] not in NOT_SHIPPED}
    if base is not None:
        shared = {f"detector.{k}": v for k, v in load_file(
            str(Path(base) / "model.safetensors")).items()}
        keep = {k: v for k, v in keep.items() if k not in shared or not torch.equal(v, shared[k])}
        meta.update(base=os.path.relpath(base, out), base_sha256=sha256(
            Path(base) / "model.safetensors"), detector=str(base))
        cfg = dataclasses.replace(cfg, train=dataclasses.replace(cfg.train, detector=str(base)))
    meta["not_shipped"] = sorted(k for k in weights if k.split(".")[-1] in NOT_SHIPPED)
    if half:
        keep = {k: v.half() if v.is_floating_point() else v for k, v in keep.items()}
        meta["half"] = True
    out.mkdir(parents=True, exist_ok=True)
    write_weights_config_meta(out, {k: v.contiguous() for k, v in keep.items()}, cfg, meta)
    return out


def load_weights(model: torch.nn.Module, weights: dict[str, torch.Tensor], source: str,
                 optional: tuple[str, ...] | list[str] = ()) -> None:
    """Load ``weights`` into ``model`` or fail in one line naming the first mismatch; keys in
    ``optional`` may be missing (the model keeps its own values there)."""
    own = model.state_dict()
    weights = {**{k: own[k] for k in optional if k in own and k not in weights}, **weights}
    missing = sorted(set(own) - set(weights))
    unexpected = sorted(set(weights) - set(own))
    if missing or unexpected:
        what = f"missing {missing[0]}" if missing else f"unexpected {unexpected[0]}"
        raise CheckpointError(f"{source} does not fit this architecture ({what}, "
                              f"{len(missing)} missing / {len(unexpected)} unexpected keys); "
                              "use the config it was trained with")
    for k, v in weights.items():
        if own[k].shape != v.shape:
            raise CheckpointError(f"{source}: {k} has shape {tuple(v.shape)}, the model expects "
                                  f"{tuple(own[k].shape)} (another class count or size?)")
    model.load_state_dict(weights)
