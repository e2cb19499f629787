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
from pathlib import Path
from typing import Any

import yaml
from safetensors.torch import save

from interactron import atomic
from interactron.checkpoint import WEIGHTS_SEAL, read_weights, weights_digest
from interactron.config import CONFIG_VERSION, Config, ConfigError, build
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


def upgrade(data: dict[str, Any], source: str, total_steps: int | None = None
            ) -> dict[str, Any]:
    """Layout-1 ``data`` (a config file's sections) in layout 2; ``total_steps``: the run's
    length, which decides what ``train.first_order_steps`` meant (first order throughout, or
    a warm-up that layout 2 cannot express). Layout-2 data is returned as it is."""
    if data.get("version") == CONFIG_VERSION:
        return data
    if "version" in data:
        raise ConfigError(f"{source}: version {data['version']!r} is no layout this "
                          f"interactron knows (it writes {CONFIG_VERSION})")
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
    build(Config, out, source)  # what layout 2 cannot read is an error here, not later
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


def migrate_checkpoint(directory: Path) -> bool:
    """Upgrade one checkpoint's ``config.yaml`` (and its digest in ``meta.json``) and its
    weights (:func:`held_weights`) in place; False if it was already of this layout."""
    path = directory / "config.yaml"
    raw = yaml.safe_load(path.read_text(encoding="utf-8"))
    meta_path = directory / "meta.json"
    meta = read_json(meta_path, "") if meta_path.is_file() else {}
    if not isinstance(raw, dict) or raw.get("version") == CONFIG_VERSION:
        return False
    data = upgrade(raw, str(path), meta.get("total_steps"))
    if (directory / "model.safetensors").is_file():
        held_weights(directory, build(Config, data, str(path)), meta)
    new = yaml.safe_dump(data, sort_keys=False).encode()
    atomic.write_bytes(path, new)
    if "config_sha256" in meta:
        atomic.write_bytes(meta_path, sealed_json({**meta, "config_sha256": sha256_bytes(new)}))
    return True


def migrate_file(path: Path) -> bool:
    """Upgrade one YAML config file (not a checkpoint's) in place, keeping its ``extends``."""
    raw = yaml.safe_load(path.read_text(encoding="utf-8")) or {}
    if not isinstance(raw, dict) or raw.get("version") == CONFIG_VERSION:
        return False
    parent = raw.pop("extends", None)
    new = upgrade(raw, str(path))
    atomic.write_bytes(path, yaml.safe_dump(({"extends": parent} if parent else {}) | new,
                                            sort_keys=False).encode())
    return True


def migrate(path: str | Path) -> list[Path]:
    """Upgrade ``path`` (a YAML file, a checkpoint, or a folder of checkpoints and runs at any
    depth); returns what was rewritten."""
    root = Path(path)
    if not root.exists():
        raise FileNotFoundError(f"{root} does not exist; pass a checkpoint, a folder of runs "
                                "or a config file")
    if root.is_file():
        return [root] if migrate_file(root) else []
    dirs = [c.parent for c in sorted(root.rglob("config.yaml"))]
    return [d / "config.yaml" for d in dirs if migrate_checkpoint(d)]
