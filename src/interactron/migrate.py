"""The one migration: configs and checkpoints of an older layout made the current one, in place.

Layout 1 is every ``config.yaml`` without a ``version`` key: its sections grew as options were
added and keys moved. Layout 2 drops the options of the learned loss that measured as ties
(docs/findings.md lists each with the commit it was measured at) and puts the departures from
the paper that stay in the ``options`` section. Layout 3 (:data:`interactron.config.
CONFIG_VERSION`) gives the test-time baselines' knobs, in ``adapt`` before, sections of their
own (``pseudo_label``, ``tent``, ``view_teacher``). A file that used a dropped option at
anything but the paper's value is refused: the code that gave its numbers is gone, so no
config of this version can say what it was.
Besides the config layout, the current layout of what interactron writes is: every JSON file
it reads back sealed; a checkpoint's ``meta.json`` recording the SHA-256 of its
``config.yaml``, of its weights where they carry no seal of their own (the bytes of shipped
weights are pinned by other keys, so they are never rewritten), and, for a method's run, of
the detector it was trained on; a training state sealed and holding its config; a store's
manifest naming every current setting. ``interactron migrate PATH`` upgrades every store,
checkpoint, run and feature cache under PATH (a checkpoint's files through one journal: all
or nothing) and every YAML config file given; what is current already is left untouched.
"""

from __future__ import annotations

import copy
import io
import json
import math
import os
from pathlib import Path
from typing import Any

import torch
import yaml
from safetensors import safe_open
from safetensors.torch import save

from interactron import atomic
from interactron.checkpoint import (
    DAMAGED_FIX,
    MIGRATE_JOURNAL,
    STATE_FIX,
    TORCH_ZIP,
    WEIGHTS_FILE,
    WEIGHTS_SEAL,
    CheckpointError,
    config_sections,
    find_detector,
    read_weights,
    weights_digest,
)
from interactron.config import (
    CONFIG_VERSION,
    LAYOUT_2_PLACE,
    Config,
    ConfigError,
    build,
    validate,
    with_values,
)
from interactron.config import _read_yaml as read_yaml
from interactron.data.store import (
    ADDED_IN,
    CURRENT,
    MANIFEST_FIX,
    StoreError,
)
from interactron.integrity import (
    DamagedFile,
    parse_json_as_written,
    read_json,
    read_json_as_written,
    seal,
    seal_bytes,
    sealed_json,
    sha256,
    sha256_bytes,
    unseal_bytes,
)
from interactron.methods import TRAINABLE, build_method
from interactron.models.detr.criterion import build_criterion
from interactron.models.detr.detector import Detector

LAYOUTS = tuple(range(1, CONFIG_VERSION + 1))  # the layouts a migration reads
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
    **{old: new for new, old in LAYOUT_2_PLACE.items()},  # layout 3: the baselines' sections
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
    """Older ``data`` with every key at its current place and the version set, unchecked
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
    ``version: 1``; up to :data:`CONFIG_VERSION`); a later one is a newer interactron's, which
    no migration makes older."""
    version = data.get("version", 1)
    if version in LAYOUTS:
        return
    if isinstance(version, int) and version > CONFIG_VERSION:
        raise ConfigError(f"{source}: version {version} is the config layout of a newer "
                          f"interactron (this one reads {CONFIG_VERSION}); use that interactron")
    raise ConfigError(f"{source}: version {version!r} is no layout this interactron knows "
                      f"(it reads 1 to {CONFIG_VERSION}); fix the version key")


def upgrade(data: dict[str, Any], source: str, total_steps: int | None = None
            ) -> dict[str, Any]:
    """Older ``data`` (a config file's sections) in the current layout; ``total_steps``: the
    run's length, which decides what ``train.first_order_steps`` meant (first order
    throughout, or a warm-up that layout 2 cannot express). Current data is returned as it is;
    data that does not validate in the current layout is refused, never written."""
    if data.get("version") == CONFIG_VERSION:
        return data
    _known(data, source)
    out = _moved(data, source, total_steps)
    validate(build(Config, out, source), source)  # what this layout cannot read: an error here
    return out


def held_weights(directory: Path, cfg: Config, meta: dict[str, Any]) -> None:
    """Drop from a method checkpoint's weights the supervisor heads its method does not hold
    (layout-1 runs saved every head): what the method's own state has, and nothing more."""
    if meta.get("method") not in TRAINABLE:
        return
    path = directory / "model.safetensors"
    weights = read_weights(path, digest=meta.get(WEIGHTS_FILE, sha256(path)))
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


def _replay(directory: Path) -> list[str]:
    """Write the files a migration's journal holds, then remove it: a migration is all or
    nothing, and one stopped after its journal is finished by the next (links followed).
    Returns the names written."""
    journal = directory / MIGRATE_JOURNAL
    files = read_json(journal, "delete it and rerun `interactron migrate`")
    for name, text in files.items():
        atomic.write_bytes((directory / name).resolve(), text.encode())
    journal.unlink()
    return list(files)


def _weights_sealed(path: Path) -> bool:
    """Whether a safetensors file carries the digest of its tensors."""
    try:
        with safe_open(str(path), framework="pt") as f:
            return WEIGHTS_SEAL in (f.metadata() or {})
    except Exception:  # safetensors' own error types: read_weights names the damage
        return False


def _meta_of_this_layout(directory: Path, meta: dict[str, Any], config: bytes,
                         cfg: Config) -> dict[str, Any]:
    """``meta`` with the digests the current layout records: of ``config`` (the config.yaml
    bytes), of weights that carry no seal (the file as it is: never rewritten), and of the
    detector a method's run was trained on (that of an exported copy's base, else of the
    weights where :func:`~interactron.checkpoint.detector_of` finds them)."""
    out = {**meta, "config_sha256": sha256_bytes(config)}
    out.setdefault("total_steps", _total_steps(meta, cfg))
    out.setdefault("finished", _finished(directory, out))
    weights = directory / "model.safetensors"
    if weights.is_file() and not _weights_sealed(weights) and WEIGHTS_FILE not in out:
        out[WEIGHTS_FILE] = sha256(weights)
        read_weights(weights, digest=out[WEIGHTS_FILE])  # one that does not read: named
    if "method" in out and "detector_sha256" not in out:
        if "base" in out:
            out["detector_sha256"] = out["base_sha256"]
        else:
            found = find_detector(directory, out, cfg.train.detector, None)
            out["detector_sha256"] = sha256(found / "model.safetensors")
    return out


def _total_steps(meta: dict[str, Any], cfg: Config) -> int:
    """The steps a run written before ``total_steps`` was recorded takes: a method's from its
    epochs and tasks, a detector's its pretraining iterations."""
    if "method" in meta:
        t = cfg.train
        return math.ceil(t.epochs * meta.get("train_tasks", 0) / t.batch_size)
    return cfg.pretrain.iterations


def _finished(directory: Path, meta: dict[str, Any]) -> bool:
    """Whether a checkpoint written before ``finished`` was recorded is its run's final one,
    as its files say: an exported (or shipped) copy is; a method's run once it wrote its test
    metrics; a detector's at its last step."""
    if not (directory / "state.pt").is_file():
        return True
    if "method" in meta:
        return (directory / "test_metrics.json").is_file()
    return meta.get("step") == meta["total_steps"]


def _state_of_this_layout(path: Path, config: dict[str, Any], total_steps: int | None
                          ) -> bytes | None:
    """The bytes of a training state in the current layout (sealed, holding its config in
    this layout: its own upgraded, else ``config``, the run's); None if it is already."""
    data = path.read_bytes()
    sealed = not data.startswith(TORCH_ZIP)
    try:
        body = unseal_bytes(data, str(path), STATE_FIX) if sealed else data
        state = torch.load(io.BytesIO(body), weights_only=False, map_location="cpu")
    except DamagedFile as exc:
        raise CheckpointError(str(exc)) from None
    except Exception as exc:  # torch / pickle raise many types for a bad file
        text = (str(exc).strip().splitlines() or [type(exc).__name__])[0]
        raise CheckpointError(f"{path} is damaged ({text}); {STATE_FIX}") from None
    if not isinstance(state, dict):
        raise CheckpointError(f"{path} is damaged (not a training state); {STATE_FIX}")
    own = state.get("config")
    if isinstance(own, dict) and own.get("version") == CONFIG_VERSION and sealed:
        return None
    state["config"] = (config if not isinstance(own, dict) else build(
        Config, upgrade(own, str(path), total_steps), str(path)).to_dict())
    buf = io.BytesIO()
    torch.save(state, buf)
    return seal_bytes(buf.getvalue())


def migrate_checkpoint(directory: Path) -> list[Path]:
    """Upgrade one checkpoint or run in place: its ``config.yaml``, the digests ``meta.json``
    keeps (:func:`_meta_of_this_layout`), its weights (:func:`held_weights`, layout-1 runs
    only) and its training state (:func:`_state_of_this_layout`); returns the files
    rewritten, none if it was of this layout. The config and meta go through a journal
    (:func:`_replay`), the state (written first, whole by itself) does not; a config that
    differs from its digest (a file cut short) is damaged, never resealed."""
    if (directory / MIGRATE_JOURNAL).is_file():
        return [directory / name for name in _replay(directory)]
    path = directory / "config.yaml"
    data, raw = _checkpoint_yaml(path)
    meta_path = directory / "meta.json"
    meta, sealed = (read_json_as_written(meta_path, DAMAGED_FIX) if meta_path.is_file()
                    else ({}, True))
    if "config_sha256" in meta and sha256_bytes(data) != meta["config_sha256"]:
        raise CheckpointError(f"{path} is damaged (it differs from the SHA-256 in meta.json), "
                              f"so it is not migrated; {DAMAGED_FIX}")
    files: dict[str, str] = {}
    new = upgrade(raw, str(path), meta.get("total_steps"))
    cfg = build(Config, new, str(path))
    if new is not raw:
        if (directory / "model.safetensors").is_file():
            held_weights(directory, cfg, meta)
        files["config.yaml"] = yaml.safe_dump(new, sort_keys=False)
    config = files["config.yaml"].encode() if files else data
    if meta_path.is_file():
        upgraded = _meta_of_this_layout(directory, meta, config, cfg)
        if upgraded != meta or not sealed:
            files["meta.json"] = sealed_json(upgraded).decode()
    done = []
    state_path = directory / "state.pt"
    if state_path.is_file():
        state = _state_of_this_layout(state_path, cfg.to_dict(), meta.get("total_steps"))
        if state is not None:
            atomic.write_bytes(state_path, state)
            done.append(state_path)
    if files:
        atomic.write_bytes(directory / MIGRATE_JOURNAL, sealed_json(files))
        done += [directory / name for name in _replay(directory)]
    return done


def migrate_store(directory: Path) -> list[Path]:
    """Upgrade a store's manifest in place: the settings it lacks written at the value every
    store collected before them had, and sealed; its keyed form, and so the store's digest
    and every key, stay as they were (:func:`~interactron.data.store.manifest_digest` of
    both is one).
    Returns the manifest if it was rewritten."""
    path = directory / "manifest.json"
    try:
        manifest, sealed = read_json_as_written(path, MANIFEST_FIX)
    except DamagedFile as exc:
        raise StoreError(str(exc)) from None
    identity = manifest.get("identity")
    if not isinstance(identity, dict) or not all(isinstance(identity.get(s), dict)
                                                 for s in CURRENT):
        raise StoreError(f"{path} is damaged (entry identity is missing or malformed); "
                         f"{MANIFEST_FIX}")
    full = dict(identity)
    for section, keys in CURRENT.items():
        lacks = [k for k in keys if k not in identity[section]]
        unknown = [k for k in lacks if k not in ADDED_IN[section]]
        if unknown:
            raise StoreError(f"{path} lacks {section}.{unknown[0]}, which every store had "
                             f"since stores were keyed: it is damaged; {MANIFEST_FIX}")
        full[section] = {**identity[section], **{k: ADDED_IN[section][k] for k in lacks}}
    coco = manifest.get("coco_checksums")
    if not isinstance(coco, dict):  # a store made before its COCO files were listed
        coco = {f"coco/{f.name}": sha256(f) for f in sorted((directory / "coco").glob("*.json"))}
    if sealed and full == identity and coco == manifest.get("coco_checksums"):
        return []
    upgraded = {**manifest, "identity": full, "coco_checksums": coco}
    atomic.write_bytes(path, sealed_json(upgraded))
    return [path]


SEALED = ("test_metrics.json", "stages.json", "progress.json", "shard.json")  # read sealed
LOG = "log.jsonl"  # one sealed JSON object a line


def _sealed_log(path: Path) -> bytes | None:
    """A run log with each line written before seals sealed; None if every line is. A last
    line a kill cut short (no line end) is kept as it is: resuming drops it."""
    data = path.read_bytes()
    lines = data.splitlines(keepends=True)
    out = []
    for k, line in enumerate(lines, 1):
        if not line.strip() or (k == len(lines) and not line.endswith(b"\n")):
            out.append(line)
            continue
        obj, sealed = parse_json_as_written(line, f"{path} line {k}", "delete that line")
        out.append(line if sealed else json.dumps(seal(obj)).encode() + b"\n")
    new = b"".join(out)
    return None if new == data else new


def seal_files(folder: Path, names: set[str]) -> list[Path]:
    """Seal, each in place, the JSON files of ``folder`` interactron reads sealed that were
    written before seals: its run's metrics and log, a reproduction's stages and evaluations,
    a collection's records, a feature cache's meta (a checkpoint's is
    :func:`migrate_checkpoint`'s); returns those rewritten."""
    wanted = [n for n in names if n in SEALED or (n == "meta.json" and "config.yaml" not in
                                                  names) or (n.endswith(".json") and
                                                             "evals" in folder.parts)]
    done = []
    for name in sorted(wanted):
        path = folder / name
        try:
            obj, sealed = read_json_as_written(path, "restore it, or delete it and rerun")
        except DamagedFile as exc:
            raise CheckpointError(str(exc)) from None
        if not sealed:
            atomic.write_bytes(path, sealed_json(obj))
            done.append(path)
    if LOG in names:
        try:
            log = _sealed_log(folder / LOG)
        except DamagedFile as exc:
            raise CheckpointError(str(exc)) from None
        if log is not None:
            atomic.write_bytes(folder / LOG, log)
            done.append(folder / LOG)
    return done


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


def _folders(root: Path) -> list[tuple[Path, set[str]]]:
    """Every folder under ``root`` (at any depth, links followed, each once) with the names
    of its files."""
    seen: set[Path] = set()
    found = []
    for folder, dirs, files in os.walk(root, followlinks=True):
        dirs.sort()
        real = Path(folder).resolve()
        if real in seen:
            dirs.clear()
            continue
        seen.add(real)
        found.append((Path(folder), set(files)))
    return found


def _shown(path: Path) -> Path:
    """``path``, or the file it reaches where a link lies on the way (what was rewritten)."""
    real = path.resolve()
    return path if real == path.absolute() else real


def migrate(path: str | Path) -> list[Path]:
    """Upgrade ``path`` (a YAML file, a checkpoint, a store, or a folder of stores,
    checkpoints and runs at any depth); returns what was rewritten. Links are followed: the
    file a link names is rewritten (and returned), the link kept."""
    root = Path(path)
    if not root.exists():
        raise FileNotFoundError(f"{root} does not exist; pass a checkpoint, a folder of runs "
                                "or a config file")
    if root.is_file():
        return [_shown(root)] if migrate_file(root) else []
    done = []
    for folder, names in _folders(root):
        if "manifest.json" in names:
            done += migrate_store(folder)
        if "config.yaml" in names:
            done += migrate_checkpoint(folder)
        done += seal_files(folder, names)
    return [_shown(p) for p in done]
