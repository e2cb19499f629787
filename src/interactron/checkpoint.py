"""Checkpoints: weights as safetensors, the config beside them, written atomically.

A checkpoint directory holds ``model.safetensors``, ``config.yaml`` (the full config it was
trained with) and ``meta.json`` (class names, image size, step); trainers add ``state.pt``
(weights, optimiser and progress in one file) for resuming. Files are serialised in memory and
written by Python, so a full disk surfaces as an OSError naming the file (torch's own writer
reports it as an opaque RuntimeError), and the previous file stays whole.

Each file is sealed (:mod:`interactron.integrity`): the weights carry the SHA-256 of their
tensors in the safetensors metadata, ``meta.json`` its own and ``config.yaml``'s, ``state.pt``
its own, with the config it was trained with; a missing or damaged file is named in one line.
Weights written before seals (some shipped in ``checkpoints/``, whose bytes other keys pin)
are verified by the SHA-256 of the file that the sealed ``meta.json`` records
(``weights_sha256``). A file of an older layout (unsealed, or lacking a digest or the state's
config) is refused in one line naming ``interactron migrate``, which upgrades it.
"""

from __future__ import annotations

import dataclasses
import hashlib
import io
import os
from pathlib import Path
from typing import Any

import torch
import yaml
from safetensors import safe_open
from safetensors.torch import save

from interactron import atomic
from interactron.config import CONFIG_VERSION, Config, ConfigError, build, with_where_of
from interactron.integrity import (
    DamagedFile,
    older_layout,
    read_json,
    seal_bytes,
    sealed_json,
    sha256,
    sha256_bytes,
    unseal_bytes,
)
from interactron.locks import exclusive
from interactron.models.detr.detector import Detector

WEIGHTS_SEAL = "interactron_sha256"  # safetensors metadata: the digest of the tensors
TORCH_ZIP = b"PK"  # how torch.save's files begin (state.pt of an older layout: unsealed)
WEIGHTS_FILE = "weights_sha256"  # meta.json: the SHA-256 of weights that carry no seal

SHIPPED = Path(__file__).resolve().parents[2] / "checkpoints"  # {preset}/{detector, method}
MIGRATE_JOURNAL = ".migrate.json"  # the files a migration writes, until all are (migrate.py)


class CheckpointError(RuntimeError):
    """A checkpoint that is missing or does not fit the model asked for."""


def article(word: str | None) -> str:
    """``word`` with its indefinite article, for messages: 'a multi-frame', 'an interactron'."""
    return f"{'an' if str(word)[:1].lower() in 'aeiou' else 'a'} {word}"


DAMAGED_FIX = ("restore it, or train it again (a stopped run: rerun its training command, which "
               "rewrites it from state.pt)")
STATE_FIX = "delete it to train the run from its start, or train into another --out"
FINISHED_FIX = ("restore it from a copy, or delete the run's directory and rerun the same command "
                "to train it again")


def save_checkpoint(directory: str | Path, model: torch.nn.Module, cfg: Config,
                    meta: dict[str, Any], state: dict[str, Any] | None = None) -> Path:
    """Write weights, config, meta (and optional trainer state), each atomically and sealed;
    the state also holds the config, so that a resume can check it."""
    d = Path(directory)
    d.mkdir(parents=True, exist_ok=True)
    tensors = {k: v.detach().contiguous() for k, v in model.state_dict().items()}
    if state is not None:  # first: resuming reads this file alone, so it is self-consistent
        buf = io.BytesIO()
        torch.save({**state, "config": cfg.to_dict()}, buf)
        atomic.write_bytes(d / "state.pt", seal_bytes(buf.getvalue()))
    write_weights_config_meta(d, tensors, cfg, meta)
    return d


def weights_digest(tensors: dict[str, torch.Tensor]) -> str:
    """SHA-256 of tensors: every name, dtype, shape and byte, in name order."""
    h = hashlib.sha256()
    for name in sorted(tensors):
        t = tensors[name].detach().cpu().contiguous()
        h.update(f"{name}|{t.dtype}|{tuple(t.shape)}\n".encode())
        h.update(t.reshape(-1).view(torch.uint8).numpy().tobytes())
    return h.hexdigest()


def write_weights_config_meta(d: Path, tensors: dict[str, torch.Tensor], cfg: Config,
                              meta: dict[str, Any]) -> None:
    """The three files every checkpoint directory holds, each written atomically and sealed:
    the weights with their digest, ``meta.json`` with its own and the config's."""
    atomic.write_bytes(d / "model.safetensors",
                       save(tensors, metadata={WEIGHTS_SEAL: weights_digest(tensors)}))
    config = yaml.safe_dump(cfg.to_dict(), sort_keys=False).encode()
    atomic.write_bytes(d / "config.yaml", config)
    atomic.write_bytes(d / "meta.json", sealed_json({**meta,
                                                     "config_sha256": sha256_bytes(config)}))


def read_weights(path: str | Path, fix: str = DAMAGED_FIX, digest: str | None = None
                 ) -> dict[str, torch.Tensor]:
    """The tensors of a safetensors file, checked against the digest of their tensors that it
    carries, else against ``digest`` (the file's SHA-256, as a sealed meta.json records it);
    one with neither is of an older layout. A missing, unreadable or damaged file raises
    :class:`CheckpointError` naming it and ``fix``."""
    path = Path(path)
    try:
        with safe_open(str(path), framework="pt") as f:
            metadata = f.metadata() or {}
            tensors = {k: f.get_tensor(k) for k in f.keys()}  # noqa: SIM118 - not a dict
    except FileNotFoundError:
        raise CheckpointError(f"{path} is missing; {fix}") from None
    except Exception as exc:  # safetensors raises its own error types for a bad file
        text = (str(exc).strip().splitlines() or [type(exc).__name__])[0]
        raise CheckpointError(f"{path} is damaged ({text}); {fix}") from None
    if WEIGHTS_SEAL in metadata:
        if metadata[WEIGHTS_SEAL] != weights_digest(tensors):
            raise CheckpointError(f"{path} is damaged (its tensors differ from their SHA-256); "
                                  f"{fix}")
    elif digest is None:
        raise CheckpointError(older_layout(path, "no SHA-256 of its tensors, and none of the "
                                           "file in meta.json", path.parent))
    elif sha256(path) != digest:
        raise CheckpointError(f"{path} is damaged (it differs from the SHA-256 in meta.json); "
                              f"{fix}")
    return tensors


def checkpoint_weights(directory: str | Path, fix: str = DAMAGED_FIX) -> dict[str, torch.Tensor]:
    """The weights of a checkpoint directory, checked (:func:`read_weights`, with the digest
    its meta.json records where it has one)."""
    d = Path(directory)
    digest = read_meta(d).get(WEIGHTS_FILE) if (d / "meta.json").is_file() else None
    return read_weights(d / "model.safetensors", fix, digest)


def check_finished_weights(directory: str | Path) -> None:
    """Check a finished run's weights against their digest, before its recorded metrics are
    reported again as the run's: damaged weights raise :class:`CheckpointError`."""
    checkpoint_weights(directory, FINISHED_FIX)


def read_state(path: Path, device: torch.device | str | None = None) -> dict[str, Any]:
    """A trainer's ``state.pt``, checked; a damaged one raises :class:`CheckpointError`."""
    try:
        data = path.read_bytes()
        if data.startswith(TORCH_ZIP):
            raise CheckpointError(older_layout(path, "written before seals", path.parent))
        body = unseal_bytes(data, str(path), STATE_FIX)
        state = torch.load(io.BytesIO(body), weights_only=False, map_location=device)
    except CheckpointError:
        raise
    except DamagedFile as exc:
        raise CheckpointError(str(exc)) from None
    except Exception as exc:  # torch / pickle raise many types for a bad file
        text = (str(exc).strip().splitlines() or [type(exc).__name__])[0]
        raise CheckpointError(f"{path} is damaged ({text}); {STATE_FIX}") from None
    if not isinstance(state, dict) or not {"model", "optimizer", "step"} <= set(state):
        raise CheckpointError(f"{path} is damaged (not a training state); {STATE_FIX}")
    version = state["config"].get("version") if isinstance(state.get("config"), dict) else None
    if version != CONFIG_VERSION:
        why = (f"its config is of layout {version or 1}" if "config" in state
               else "it holds no config")
        raise CheckpointError(older_layout(path, why, path.parent))
    return state


def read_meta(directory: str | Path) -> dict[str, Any]:
    """A checkpoint's ``meta.json``, checked (its seal, and class names and image size where
    it has them)."""
    d = Path(directory)
    if not (d / "meta.json").is_file() and not (d / "model.safetensors").is_file():
        raise CheckpointError(f"no checkpoint in {d}; train one first (or pass its directory)")
    try:
        meta = read_json(d / "meta.json", DAMAGED_FIX)
    except DamagedFile as exc:
        raise CheckpointError(str(exc)) from None
    if not isinstance(meta.get("categories", []), list) or not isinstance(
            meta.get("image_size", 0), int):
        raise CheckpointError(f"{d / 'meta.json'} is damaged (malformed categories or "
                              f"image_size); {DAMAGED_FIX}")
    lacks = [key for key in ("config_sha256", *(("detector_sha256",) if "method" in meta
                                                 else ())) if key not in meta]
    if lacks:
        raise CheckpointError(older_layout(d / "meta.json", f"it lacks {lacks[0]}", d))
    return meta


def config_sections(path: Path, data: bytes) -> dict[str, Any]:
    """The sections of a checkpoint's ``config.yaml`` (its bytes ``data``); one that is no
    UTF-8 YAML mapping is damaged."""
    try:
        raw = yaml.safe_load(data.decode("utf-8"))
    except (UnicodeDecodeError, yaml.YAMLError) as exc:
        raise CheckpointError(f"{path} is damaged (not UTF-8 YAML: {str(exc).splitlines()[0]})"
                              f"; {DAMAGED_FIX}") from None
    if not isinstance(raw, dict):
        raise CheckpointError(f"{path} is damaged (not a mapping of sections); {DAMAGED_FIX}")
    return raw


def read_config(directory: str | Path, meta: dict[str, Any] | None = None) -> Config:
    """A checkpoint's ``config.yaml``, checked against ``meta``'s digest where it has one and
    against this interactron's layout (``version``; :mod:`interactron.migrate` upgrades)."""
    path = Path(directory) / "config.yaml"
    try:
        data = path.read_bytes()
    except FileNotFoundError:
        raise CheckpointError(f"{path} is missing; {DAMAGED_FIX}") from None
    if meta is not None and sha256_bytes(data) != meta["config_sha256"]:
        if (path.parent / MIGRATE_JOURNAL).is_file():
            raise CheckpointError(f"{path.parent} is half migrated (`interactron migrate` "
                                  "was stopped while it rewrote the folder); rerun "
                                  f"`interactron migrate {path.parent}` to finish it")
        raise CheckpointError(f"{path} is damaged (it differs from the SHA-256 in meta.json); "
                              f"{DAMAGED_FIX}")
    raw = config_sections(path, data)
    if isinstance(raw.get("version"), int) and raw["version"] > CONFIG_VERSION:
        raise CheckpointError(f"{path} is of a newer config layout (version {raw['version']}, "
                              f"this interactron reads {CONFIG_VERSION}); use the interactron "
                              "that wrote it")
    if raw.get("version") != CONFIG_VERSION:
        raise CheckpointError(f"{path} was written in an older layout (version "
                              f"{raw.get('version', 1)}, this interactron reads "
                              f"{CONFIG_VERSION}); run `interactron migrate {Path(directory)}`")
    try:
        return build(Config, raw, str(path))
    except ConfigError as exc:
        raise CheckpointError(f"{exc} (a damaged file, or one of another version); "
                              f"{DAMAGED_FIX}") from None


def read_checkpoint(directory: str | Path) -> tuple[dict[str, torch.Tensor], Config, dict]:
    """(weights, config, meta) of a checkpoint directory, each file checked; an exported one
    is completed from the detector it names (``meta['base']``) and cast back to float32."""
    d = Path(directory)
    if not (d / "model.safetensors").is_file():
        what = "no checkpoint" if not (d / "meta.json").is_file() else "no model.safetensors"
        raise CheckpointError(f"{what} in {d}; train one first (or pass its directory)")
    meta = read_meta(d)
    cfg = read_config(d, meta)
    weights = read_weights(d / "model.safetensors", digest=meta.get(WEIGHTS_FILE))
    if meta.get("half"):
        weights = {k: v.float() if v.dtype == torch.float16 else v for k, v in weights.items()}
    if "base" in meta:
        base = d / meta["base"]
        if not (base / "model.safetensors").is_file():
            raise CheckpointError(f"{d} is exported against the detector {base}, which is "
                                  "missing; keep the two directories side by side")
        if sha256(base / "model.safetensors") != meta.get("base_sha256"):
            raise CheckpointError(f"{d} was exported against another detector than {base}; "
                                  "export it again")
        full = {f"detector.{k}": v for k, v in read_weights(
            base / "model.safetensors", digest=meta["base_sha256"]).items()}
        weights = {**full, **weights}
    return weights, cfg, meta


def load_detector(directory: str | Path) -> tuple[Detector, Config, dict[str, Any]]:
    """(frozen-in-eval-mode detector, its config, its meta) from a checkpoint directory."""
    weights, cfg, meta = read_checkpoint(directory)
    model = Detector(cfg.detector, len(meta["categories"]), meta["image_size"])
    load_weights(model, weights, str(directory))
    return model.eval(), cfg, meta


def total_steps(meta: dict[str, Any], directory: str | Path) -> int:
    """The steps a run's training takes in all, as its meta records (an older meta without it
    is upgraded by ``interactron migrate``)."""
    if "total_steps" not in meta:
        raise CheckpointError(older_layout(Path(directory) / "meta.json",
                                           "it lacks total_steps", directory))
    return int(meta["total_steps"])


def is_finished(directory: str | Path, meta: dict[str, Any] | None = None) -> bool:
    """Whether a checkpoint is its run's final one (weights averaged, for a method), as its
    meta says: a run writes ``finished`` with each checkpoint, so one without it has none."""
    meta = read_meta(Path(directory)) if meta is None else meta
    return bool(meta.get("finished", False))


def require_finished(directory: str | Path, allow_unfinished: bool = False,
                     what: str | None = "evaluate") -> None:
    """Refuse a checkpoint of a run that has not finished, in one line saying how far it got,
    unless ``allow_unfinished``; ``what`` the command's --allow-unfinished does, if it has
    one (None: ``train``, which takes a finished detector only)."""
    d = Path(directory)
    meta = read_meta(d)
    read_config(d, meta)  # one whose config does not read is refused here, in its words
    if allow_unfinished or is_finished(d, meta):
        return
    kind = "training" if "method" in meta else "pretraining"
    averaged = ", its weights not yet averaged" if "method" in meta else ""
    allow = (f", or pass --allow-unfinished to {what} its last checkpoint as it is" if what
             else "; a run trained on it would no longer match it once it finishes")
    raise CheckpointError(f"{d} is an unfinished run (step {meta.get('step', 0)} of "
                          f"{total_steps(meta, d)}{averaged}); finish it by rerunning its "
                          f"{kind} command{allow}")


def is_shipped(directory: str | Path) -> bool:
    """Whether ``directory`` is one of the checkpoints shipped with the code (never written)."""
    return SHIPPED in Path(directory).resolve().parents


def detector_of(directory: str | Path) -> Path:
    """The pretrained detector a checkpoint builds on (its frozen backbone + encoder): the
    checkpoint itself for a detector, the detector an exported copy names beside it, else the
    one it was trained on: where the run recorded it relative to itself, where its config
    names it (from here, or from where the run was trained: an ancestor of the run), the one
    whose weights are the recorded ones."""
    d = Path(directory)
    meta = read_meta(d)
    if "method" not in meta:
        return d
    if "base" in meta:
        return d / meta["base"]
    return find_detector(d, meta, read_config(d, meta).train.detector,
                         meta["detector_sha256"])


def find_detector(d: Path, meta: dict[str, Any], configured: str, digest: str | None) -> Path:
    """Where the detector of run ``d`` (its ``meta``, the detector its config names) lies: the
    first place :func:`detector_of` tries that holds weights of SHA-256 ``digest`` (None, for
    a migration that records it: any weights)."""
    given = Path(meta.get("detector") or configured)
    candidates = ([Path(os.path.normpath(d / meta["detector_relative"]))]
                  if "detector_relative" in meta else [])
    candidates.append(given)
    if not given.is_absolute():
        candidates += [ancestor / given for ancestor in d.resolve().parents]
    for c in candidates:
        weights = c / "model.safetensors"
        if weights.is_file() and (digest is None or sha256(weights) == digest):
            return c
    other = next((c for c in candidates if (c / "model.safetensors").is_file()), None)
    if other is not None:  # a detector where the run names it, of other weights: damaged?
        checkpoint_weights(other)  # raises, naming the damaged file
        raise CheckpointError(f"{d} was trained on the detector {given}, and {other} holds "
                              "other weights than the recorded ones (retrained or replaced "
                              "since); put back the detector it was trained on")
    which = "with the recorded weights " if digest else ""
    raise CheckpointError(f"{d} was trained on the detector {given}, and no detector {which}is "
                          f"there (from {Path.cwd()}) or beside the run; run from the directory "
                          "it was trained in, or put the detector back")


def relative_detector(run: Path, detector: str | Path) -> str:
    """Where ``detector`` lies seen from ``run`` (what :func:`detector_of` tries first)."""
    return os.path.relpath(Path(detector).resolve(), Path(run).resolve())


NOT_SHIPPED = ("cost_table",)  # training state only (the exploration table), not for inference


def export_checkpoint(src: str | Path, dst: str | Path, base: str | Path | None = None,
                      half: bool = True, where_of: Config | None = None) -> Path:
    """A compact copy of a checkpoint for shipping: without the training state, the detector
    weights it shares with ``base`` (an exported detector) left out, floats in float16; with
    ``where_of`` (a preset's config) its paths and threads are that config's, not those of the
    machine that trained it."""
    out = Path(dst)
    with exclusive(out, "checkpoint directory"):  # an unusable one fails before any work
        return _export(src, out, base, half, where_of)


def _export(src: str | Path, out: Path, base: str | Path | None, half: bool,
            where_of: Config | None) -> Path:
    weights, cfg, meta = read_checkpoint(src)
    if where_of is not None:
        cfg = with_where_of(cfg, where_of)
    meta = {k: v for k, v in meta.items() if k not in ("detector_relative", "config_sha256",
                                                       WEIGHTS_FILE)}
    keep = {k: v for k, v in weights.items() if k.split(".")[-1] not in NOT_SHIPPED}
    if base is not None:
        shared = {f"detector.{k}": v for k, v in checkpoint_weights(base).items()}
        keep = {k: v for k, v in keep.items() if k not in shared or not torch.equal(v, shared[k])}
        digest = sha256(Path(base) / "model.safetensors")  # the detector a copy is keyed by
        meta.update(base=os.path.relpath(base, out), base_sha256=digest, detector=str(base),
                    detector_sha256=digest)
        cfg = dataclasses.replace(cfg, train=dataclasses.replace(cfg.train, detector=str(base)))
    meta["not_shipped"] = sorted({*meta.get("not_shipped", ()),  # left out of an export before
                                  *(k for k in weights if k.split(".")[-1] in NOT_SHIPPED)})
    meta["finished"] = is_finished(src, meta)  # kept: a copy is as final as its run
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
