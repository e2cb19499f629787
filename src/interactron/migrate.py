"""The one migration: configs and checkpoints written in layout 1 made layout 2, in place.

Layout 1 is every ``config.yaml`` without a ``version`` key: its sections grew as options were
added and keys moved. Layout 2 (:data:`interactron.config.CONFIG_VERSION`) drops the options
of the learned loss that measured as ties (docs/findings.md lists each with the commit it was
measured at) and puts the departures from the paper that stay in the ``options`` section.
A file that used a dropped option at anything but the paper's value is refused: the code that
gave its numbers is gone, so no config of this version can say what it was.
``interactron migrate PATH`` rewrites every checkpoint under PATH (its ``config.yaml``, and the
digest ``meta.json`` keeps of it) and every YAML config file given.
"""

from __future__ import annotations

import copy
import os
from pathlib import Path
from typing import Any

import yaml
from safetensors.torch import save

from interactron import atomic
from interactron.checkpoint import (
    DAMAGED_FIX,
    MIGRATE_JOURNAL,
    WEIGHTS_SEAL,
    CheckpointError,
    config_sections,
    read_weights,
    weights_digest,
)
from interactron.config import CONFIG_VERSION, Config, ConfigError, build, validate, with_values
from interactron.config import _read_yaml as read_yaml
from interactron.integrity import read_json, sealed_json, sha256_bytes
from interactron.methods import TRAINABLE, build_method
from interactron.models.detr.criterion import build_criterion
from interactron.models.detr.detector import Detector

REMOVED_AT = "1da0170"  # the last commit whose code has the dropped options
MOVED = {  # layout-1 key -> its layout-2 place (older keys first: they moved twice)
    "train.adapted": "adapt.theta",
    "train.alpha": "adapt.alpha",
    "train.inner_clip": "adapt.inner_clip",
    "train.repeat_first_frame": "adapt.repeat_first_frame",
    "test_time.pseudo_threshold": "adapt.pseudo_threshold",
    "test_time.pseudo_lr": "adapt.pseudo_lr",
    "test_time.tent_lr": "adapt.tent_lr",
    "adapt.inner_clip": "options.inner_clip",
    "adapt.view_prior": "options.view_prior",
    "train.theta_frames": "options.theta_frame",
    "train.trajectory_cost": "options.trajectory_cost",
}
DROPPED = {  # layout-1 option -> its paper value, the only one layout 2 can express
    "supervisor.loss_form": "norm", "supervisor.target_frames": "all",
    "supervisor.pose_tokens": False, "adapt.learned_alpha": False, "adapt.steps": 1,
    "train.multi_step_loss": 0, "train.align_loss": 0.0, "train.phi_frames": "all",
    "train.second_order": True,
    "train.supervisor_init": "",
}
# options whose value means nothing unless another is set: dropped whatever their value then
INERT = {"train.lr_alpha": ("adapt.learned_alpha", False),
         "train.align_target": ("train.align_loss", 0.0),
         "supervisor.target_frames": ("supervisor.loss_form", "norm")}


def _pop(data: dict[str, Any], dotted: str) -> tuple[bool, Any]:
    section, key = dotted.split(".")
    part = data.get(section)
    if not isinstance(part, dict) or key not in part:
        return False, None
    value = part.pop(key)
    if not part:
        del data[section]
    return True, value


def _get(data: dict[str, Any], dotted: str, default: Any) -> Any:
    section, key = dotted.split(".")
    return (data.get(section) or {}).get(key, default)


def _moved(data: dict[str, Any], source: str, total_steps: int | None = None
           ) -> dict[str, Any]:
    """Layout-1 ``data`` with every key at its layout-2 place and the version set, unchecked
    (a file that extends another is checked merged over it)."""
    out = copy.deepcopy(data)
    for old, new in MOVED.items():
        found, value = _pop(out, old)
        if found:
            section, key = new.split(".")
            if key in out.setdefault(section, {}):
                raise ConfigError(f"{source}: both '{old}' and '{new}' are given; keep one")
            out[section][key] = value
    for dotted, (switch, off) in INERT.items():
        if _get(out, switch, off) == off:
            _pop(out, dotted)
    for dotted, paper in DROPPED.items():
        found, value = _pop(out, dotted)
        if found and value != paper:
            raise ConfigError(f"{source}: '{dotted}: {value!r}' is an option measured as a tie "
                              f"and removed (docs/findings.md); its code is at commit "
                              f"{REMOVED_AT}")
    found, steps = _pop(out, "train.first_order_steps")
    if found and steps:
        if total_steps is None or steps < total_steps:
            raise ConfigError(f"{source}: 'train.first_order_steps: {steps}' is MAML++'s "
                              "first-order warm-up, measured as a tie and removed "
                              f"(docs/findings.md); its code is at commit {REMOVED_AT}")
        out.setdefault("options", {})["theta_first_order"] = True
    out["version"] = CONFIG_VERSION
    return out


def _known(data: dict[str, Any], source: str) -> None:
    """Refuse ``data`` unless it names a layout this interactron knows (1: no version, or
    ``version: 1``); a later one is a newer interactron's, which no migration makes older."""
    version = data.get("version", 1)
    if version in (1, CONFIG_VERSION):
        return
    if isinstance(version, int) and version > CONFIG_VERSION:
        raise ConfigError(f"{source}: version {version} is the config layout of a newer "
                          f"interactron (this one reads {CONFIG_VERSION}); use that interactron")
    raise ConfigError(f"{source}: version {version!r} is no layout this interactron knows "
                      f"(it reads 1 and {CONFIG_VERSION}); fix the version key")


def upgrade(data: dict[str, Any], source: str, total_steps: int | None = None
            ) -> dict[str, Any]:
    """Layout-1 ``data`` (a config file's sections) in layout 2; ``total_steps``: the run's
    length, which decides what ``train.first_order_steps`` meant (first order throughout, or
    a warm-up that layout 2 cannot express). Layout-2 data is returned as it is; data that
    does not validate in layout 2 is refused, never written."""
    if data.get("version") == CONFIG_VERSION:
        return data
    _known(data, source)
    out = _moved(data, source, total_steps)
    validate(build(Config, out, source), source)  # what layout 2 cannot read: an error here
    return out


def held_weights(directory: Path, cfg: Config, meta: dict[str, Any]) -> None:
    """Drop from a method checkpoint's weights the supervisor heads its method does not hold
    (layout-1 runs saved every head): what the method's own state has, and nothing more."""
    if meta.get("method") not in TRAINABLE:
        return
    path = directory / "model.safetensors"
    weights = read_weights(path)
    classes = len(meta["categories"])
    method = build_method(meta["method"], cfg, Detector(cfg.detector, classes,
                                                        meta["image_size"]),
                          build_criterion(cfg.detector, classes), meta.get("frames", 1),
                          meta.get("train_tasks", 0))
    own = method.state_dict()
    keep = {k: v.contiguous() for k, v in weights.items() if k in own}
    if len(keep) < len(weights):
        atomic.write_bytes(path, save(keep, metadata={WEIGHTS_SEAL: weights_digest(keep)}))


def _checkpoint_yaml(path: Path) -> tuple[bytes, dict[str, Any]]:
    """A checkpoint's ``config.yaml``: its bytes and sections (:func:`config_sections`)."""
    data = path.read_bytes()
    return data, config_sections(path, data)


def _replay(directory: Path) -> None:
    """Write the files a migration's journal holds, then remove it: a migration is all or
    nothing, and one stopped after its journal is finished by the next (links followed)."""
    journal = directory / MIGRATE_JOURNAL
    files = read_json(journal, "delete it and rerun `interactron migrate`")
    for name, text in files.items():
        atomic.write_bytes((directory / name).resolve(), text.encode())
    journal.unlink()


def migrate_checkpoint(directory: Path) -> bool:
    """Upgrade one checkpoint's ``config.yaml`` (and its digest in ``meta.json``) and its
    weights (:func:`held_weights`) in place; False if it was already of this layout. The two
    files go through a journal (:func:`_replay`); a config that differs from its digest (a
    file cut short) is damaged, never resealed."""
    if (directory / MIGRATE_JOURNAL).is_file():
        _replay(directory)
        return True
    path = directory / "config.yaml"
    data, raw = _checkpoint_yaml(path)
    if raw.get("version") == CONFIG_VERSION:
        return False
    meta_path = directory / "meta.json"
    meta = read_json(meta_path, DAMAGED_FIX) if meta_path.is_file() else {}
    if "config_sha256" in meta and sha256_bytes(data) != meta["config_sha256"]:
        raise CheckpointError(f"{path} is damaged (it differs from the SHA-256 in meta.json), "
                              f"so it is not migrated; {DAMAGED_FIX}")
    new = upgrade(raw, str(path), meta.get("total_steps"))
    if (directory / "model.safetensors").is_file():
        held_weights(directory, build(Config, new, str(path)), meta)
    text = yaml.safe_dump(new, sort_keys=False)
    files = {"config.yaml": text}
    if "config_sha256" in meta:
        files["meta.json"] = sealed_json({**meta, "config_sha256": sha256_bytes(
            text.encode())}).decode()
    atomic.write_bytes(directory / MIGRATE_JOURNAL, sealed_json(files))
    _replay(directory)
    return True


def _of_this_layout(path: Path, merged: dict[str, Any], own: dict[str, Any]) -> bool:
    """Whether a config file (``own``: its keys; ``merged``: over its parents) is of this
    layout: a version of its own, or one its parents give it and keys this layout knows."""
    _known(own, str(path))
    if own.get("version") == CONFIG_VERSION:
        return True
    if merged.get("version") != CONFIG_VERSION:
        return False
    try:
        build(Config, merged, str(path))
    except ConfigError:
        return False  # a layout-1 file extending one of this layout
    return True


def _parents(real: Path, parent: str | None) -> dict[str, Any]:
    """The keys a config file's parents give it, in this layout (as they will read once
    migrated themselves); {} without ``extends``."""
    if not parent:
        return {}
    source = real.parent / parent
    base = read_yaml(source)
    if base.get("version") == CONFIG_VERSION:
        return base
    _known(base, str(source))
    return _moved(base, str(source))


def migrate_file(path: Path) -> bool:
    """Upgrade one YAML config file (not a checkpoint's) in place, keeping its ``extends``
    (a link: the file it names); checked merged over its parents, as a command reads it.
    False, and the file untouched, if it is of this layout."""
    real = path.resolve()
    merged = read_yaml(real)  # one line for a file that is no UTF-8 YAML mapping
    own = yaml.safe_load(real.read_text(encoding="utf-8")) or {}
    parent = own.pop("extends", None)
    if _of_this_layout(path, merged, own):
        return False
    base = _parents(real, parent)
    new = _moved(own, str(path))
    with_values(build(Config, base, str(path)), new, str(path))
    atomic.write_bytes(real, yaml.safe_dump(({"extends": parent} if parent else {}) | new,
                                            sort_keys=False).encode())
    return True


def _checkpoints(root: Path) -> list[Path]:
    """The folders under ``root`` (at any depth, links followed, each once) that hold a
    ``config.yaml``."""
    seen: set[Path] = set()
    found = []
    for folder, dirs, files in os.walk(root, followlinks=True):
        dirs.sort()
        real = Path(folder).resolve()
        if real in seen:
            dirs.clear()
            continue
        seen.add(real)
        if "config.yaml" in files:
            found.append(Path(folder))
    return found


def _shown(path: Path) -> Path:
    """``path``, or the file it reaches where a link lies on the way (what was rewritten)."""
    real = path.resolve()
    return path if real == path.absolute() else real


def migrate(path: str | Path) -> list[Path]:
    """Upgrade ``path`` (a YAML file, a checkpoint, or a folder of checkpoints and runs at any
    depth); returns what was rewritten. Links are followed: the file a link names is
    rewritten (and returned), the link kept."""
    root = Path(path)
    if not root.exists():
        raise FileNotFoundError(f"{root} does not exist; pass a checkpoint, a folder of runs "
                                "or a config file")
    if root.is_file():
        return [_shown(root)] if migrate_file(root) else []
    return [_shown(d / "config.yaml") for d in _checkpoints(root) if migrate_checkpoint(d)]
