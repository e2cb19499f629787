"""Checkpoints: weights as safetensors, the config beside them, written atomically.

A checkpoint directory holds ``model.safetensors``, ``config.yaml`` (the full config it was
trained with) and ``meta.json`` (class names, image size, step); trainers add ``state.pt``
(weights, optimiser and progress in one file) for resuming. Files are serialised in memory and
written by Python, so a full disk surfaces as an OSError naming the file (torch's own writer
reports it as an opaque RuntimeError), and the previous file stays whole.
"""

from __future__ import annotations

import io
import json
from pathlib import Path
from typing import Any

import torch
import yaml
from safetensors.torch import load_file, save

from interactron import atomic
from interactron.config import Config, build


class CheckpointError(RuntimeError):
    """A checkpoint that is missing or does not fit the model asked for."""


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
    atomic.write_bytes(d / "model.safetensors", save(tensors))
    for name, text in (("config.yaml", yaml.safe_dump(cfg.to_dict(), sort_keys=False)),
                       ("meta.json", json.dumps(meta, indent=1))):
        atomic.write_bytes(d / name, text.encode())
    return d


def read_checkpoint(directory: str | Path) -> tuple[dict[str, torch.Tensor], Config, dict]:
    """(weights, config, meta) of a checkpoint directory."""
    d = Path(directory)
    if not (d / "model.safetensors").is_file():
        raise CheckpointError(f"no checkpoint in {d}; train one first (or pass its directory)")
    cfg = build(Config, yaml.safe_load((d / "config.yaml").read_text()), str(d / "config.yaml"))
    return load_file(str(d / "model.safetensors")), cfg, json.loads((d / "meta.json").read_text())


def load_weights(model: torch.nn.Module, weights: dict[str, torch.Tensor], source: str) -> None:
    """Load ``weights`` into ``model`` or fail in one line naming the first mismatch."""
    own = model.state_dict()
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
