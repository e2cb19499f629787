"""`interactron import-weights`: the authors' released weights (github.com/allenai/interactron)
and public DETR checkpoints as interactron checkpoints that ``evaluate`` and ``train`` read.

A file is a ``torch.save`` of ``{'model': state_dict}`` (or the bare state dict). Its DETR is the
official facebookresearch layout (``backbone.0.body.*``, ``input_proj``, ``transformer.*``,
``query_embed``, ``class_embed``, ``bbox_embed``), bare or under ``detector.`` (their methods)
or ``model.`` (their single-frame wrapper); their Interactron's supervisor is under
``fusion.`` (a GPT: ``img_feature_embedding``, ``prediction_embedding``, ``model.*``,
``loss_decoder``, ``action_decoder``, ``action_tokens``). The key mapping and the
architecture differences are in docs/release-weights.md. A file that does not fit the config
(a missing or unexpected key, a shape, the class count) is refused in one line naming the
first mismatch; nothing is loaded silently: every key of the file is mapped, or named as
unused by the authors' forward pass, and every value the import sets in the checkpoint's
config is printed.
"""

from __future__ import annotations

import json
import re
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import torch
from torch import Tensor

from interactron.checkpoint import save_checkpoint
from interactron.config import Config, with_values
from interactron.integrity import sha256
from interactron.models.detr.detector import DETR_PREFIXES, Detector, from_detr_state_dict

METHODS = ("detector", "single-frame", "multi-frame", "interactron-rand", "interactron")
DETECTOR_PREFIXES = ("detector.", "model.", "")  # their methods, their single-frame, DETR's
DETR_PROBE = "backbone.0.body.conv1.weight"  # a key every DETR-R50 state dict holds
Shapes = dict[str, tuple[int, ...]]


class WeightsError(ValueError):
    """A weights file that is not what it claims, in one line naming the first mismatch."""


@dataclass(frozen=True)
class Setting:
    """A config value the authors' architecture needs, and where it comes from."""

    key: str  # section.key
    value: Any
    why: str


def authors_settings(frames: int) -> list[Setting]:
    """The config values of the authors' Interactron that its file's shapes do not show."""
    return [
        Setting("supervisor.head_activation", "relu",
                "their loss and action decoders are DETR's MLP (ReLU); the paper says GeLU"),
        Setting("supervisor.out_proj", True, "their GPT projects after ln_f (model.head)"),
        Setting("supervisor.policy_in_loss", True,
                "one pass over frames and action tokens gives the loss and the policy"),
        Setting("supervisor.policy_causal", False,
                "their attention mask is all ones: every action token sees every frame"),
        Setting("supervisor.policy_tokens", frames,
                "one action token a frame, the last one's output unused"),
        Setting("adapt.theta", "decoder_and_heads_no_in_proj",
                "their inner step skips nn.MultiheadAttention's in-projections"),
        Setting("adapt.alpha", 1e-3, "their ADAPTIVE_LR"),
        Setting("options.inner_clip", 0.01, "their sgd_step clips each element of alpha * g"),
    ]


# --- reading a file -----------------------------------------------------------------------
def read_state(path: str | Path) -> dict[str, Tensor]:
    """The state dict of a ``torch.save`` file (its ``model`` entry, where it has one)."""
    try:
        obj = torch.load(Path(path), map_location="cpu", weights_only=True)
    except FileNotFoundError:
        raise WeightsError(f"{path} does not exist; give the weights file to import") from None
    except Exception as exc:  # torch / pickle raise many types for a bad file
        text = (str(exc).strip().splitlines() or [type(exc).__name__])[0]
        raise WeightsError(f"{path} is no torch weights file ({text}); give a .pt / .pth "
                           "file written by torch.save") from None
    state = obj.get("model", obj) if isinstance(obj, dict) else obj
    if not isinstance(state, dict) or not all(isinstance(v, Tensor) for v in state.values()):
        raise WeightsError(f"{path} holds no state dict of tensors (nor one under 'model')")
    return state


def split_prefix(state: dict[str, Tensor], prefix: str) -> dict[str, Tensor]:
    """The entries of ``state`` under ``prefix``, without it."""
    return {k[len(prefix):]: v for k, v in state.items() if k.startswith(prefix)}


def detector_prefix(state: dict[str, Tensor], source: str) -> str:
    """Under which prefix ``state`` holds its DETR."""
    for prefix in DETECTOR_PREFIXES:
        if prefix + DETR_PROBE in state:
            return prefix
    raise WeightsError(f"{source} holds no DETR-R50 (no {DETR_PROBE}, bare or under "
                       "detector. / model.); give a DETR or Interactron checkpoint")


# --- checking a state dict against a layout -------------------------------------------------
def check_layout(state: dict[str, Tensor], want: Shapes, source: str,
                 optional: Callable[[str], bool] = lambda key: False) -> None:
    """Refuse ``state`` unless it holds exactly ``want``'s keys (plus ``optional`` ones) at
    their shapes, in one line naming the first mismatch: a missing key, an unexpected key,
    the class count, a shape."""
    missing = [k for k in want if k not in state]
    unexpected = sorted(k for k in state if k not in want and not optional(k))
    if missing:
        raise WeightsError(f"{source}: missing {missing[0]} ({len(missing)} keys missing); "
                           "is it the method --method names?")
    if unexpected:
        raise WeightsError(f"{source}: unexpected {unexpected[0]} ({len(unexpected)} keys "
                           "unexpected); is it the method --method names?")
    check_classes(state, want, source)
    for k, shape in want.items():
        if tuple(state[k].shape) != shape:
            raise WeightsError(f"{source}: {k} has shape {tuple(state[k].shape)}, the config "
                               f"expects {shape}; pass the config it was trained with")


def check_classes(state: dict[str, Tensor], want: Shapes, source: str) -> None:
    """The class count first: the one mismatch a config value (detector.num_classes) fixes."""
    for k in want:
        if k.endswith("class_embed.weight") and tuple(state[k].shape) != want[k]:
            have, need = state[k].shape[0] - 1, want[k][0] - 1
            raise WeightsError(f"{source}: {k} has {have} classes + no-object, the config "
                               f"{need}; pass --set detector.num_classes={have} if it is "
                               "meant")


# --- the detector -------------------------------------------------------------------------
def detr_name(key: str) -> str:
    """The official DETR name of a key of :class:`Detector`'s state dict."""
    for src, dst in DETR_PREFIXES:
        if key.startswith(dst):
            return src + key[len(dst):]
    raise KeyError(key)


def detr_layout(cfg: Config, categories: int) -> Shapes:
    """Keys (official DETR names) and shapes of the config's detector, built on no device."""
    with torch.device("meta"):
        det = Detector(cfg.detector, categories, cfg.sim.image_size)
    return {detr_name(k): tuple(v.shape) for k, v in det.state_dict().items()}


def detector_weights(state: dict[str, Tensor], cfg: Config, categories: int, source: str
                     ) -> dict[str, Tensor]:
    """The detector's weights (this project's names) from a file's DETR, checked."""
    part = split_prefix(state, detector_prefix(state, source))
    check_layout(part, detr_layout(cfg, categories), source)
    return from_detr_state_dict(part)


# --- the supervisor -----------------------------------------------------------------------
RENAMES = (  # this project's supervisor key -> the authors' fusion key (re.sub patterns)
    (r"^image_embed\.", "img_feature_embedding."),
    (r"^det_embed\.", "prediction_embedding."),
    (r"^blocks\.(\d+)\.(ln1|ln2|mlp)\.", r"model.blocks.\1.\2."),
    (r"^blocks\.(\d+)\.proj\.", r"model.blocks.\1.attn.proj."),
    (r"^ln_f\.", "model.ln_f."),
    (r"^out_proj\.weight$", "model.head.weight"),
)
HEAD_RENAMES = {"loss_head": "loss_decoder", "policy_head": "action_decoder"}
QKV = ("query", "key", "value")  # the order of this project's fused qkv projection
POSITIONS, TOKENS = "model.seq_pos_embed", "action_tokens"
UNUSED = (  # authors' fusion keys their Interactron's forward never reads
    r"model\.pos_emb", r"box_decoder\..*", r"logit_decoder\..*", r"model\.blocks\.\d+\.attn\.mask")


def fusion_name(key: str) -> str | None:
    """The authors' fusion key of a plain (renamed) supervisor key; None for the others."""
    m = re.match(r"^(loss_head|policy_head)\.(\d+)\.(weight|bias)$", key)
    if m:  # Sequential(Linear, act, Linear, act, Linear) -> MLP.layers.{0, 1, 2}
        return f"{HEAD_RENAMES[m[1]]}.layers.{int(m[2]) // 2}.{m[3]}"
    for pattern, repl in RENAMES:
        if re.match(pattern, key):
            return re.sub(pattern, repl, key)
    return None


def fusion_layout(sup: torch.nn.Module) -> Shapes:
    """Keys and shapes of the authors' fusion state dict that fill ``sup`` (a Supervisor)."""
    out: Shapes = {}
    for key, v in sup.state_dict().items():
        name, shape = fusion_name(key), tuple(v.shape)
        if name is not None:
            out[name] = shape
        elif m := re.match(r"^blocks\.(\d+)\.qkv\.(weight|bias)$", key):
            for part in QKV:
                out[f"model.blocks.{m[1]}.attn.{part}.{m[2]}"] = (shape[0] // 3, *shape[1:])
        elif key == "policy_tokens":
            out[TOKENS] = (1, *shape)
        elif key != "pos":
            raise WeightsError(f"the config's supervisor has {key}, which the authors' "
                               "Interactron has no counterpart of")
    tokens = out.get(TOKENS, (1, 0))[1]
    out[POSITIONS] = (1, sup.pos.shape[0] + tokens, sup.pos.shape[1])
    return out


def interactron_layout(cfg: Config, categories: int) -> Shapes:
    """Keys and shapes of an authors' Interactron file for ``cfg``: their DETR under
    ``detector.``, their GPT supervisor under ``fusion.`` (the keys their forward reads)."""
    from interactron.methods import build_method
    from interactron.models.detr.criterion import build_criterion

    with torch.device("meta"):
        sup = build_method("interactron", cfg, Detector(cfg.detector, categories,
                                                        cfg.sim.image_size),
                           build_criterion(cfg.detector, categories),
                           cfg.collect.depth + 1).supervisor
    return {**{f"detector.{k}": s for k, s in detr_layout(cfg, categories).items()},
            **{f"fusion.{k}": s for k, s in fusion_layout(sup).items()}}


def slot_order(frames: int, image_tokens: int, det_tokens: int) -> Tensor:
    """For each of this project's frame-major token slots (frame f: its image tokens, then
    its detection tokens) the authors' slot: every frame's image tokens, then every frame's
    detection tokens, then the action tokens."""
    f = torch.arange(frames)[:, None]
    image = f * image_tokens + torch.arange(image_tokens)
    det = frames * image_tokens + f * det_tokens + torch.arange(det_tokens)
    return torch.cat([image, det], 1).flatten()


def is_unused(key: str) -> bool:
    return any(re.fullmatch(p, key) for p in UNUSED)


def supervisor_weights(fusion: dict[str, Tensor], sup: Any, source: str) -> dict[str, Tensor]:
    """The supervisor's weights from the authors' fusion state dict, checked: positions
    reordered frame-major, each action token's position folded into it, q / k / v fused."""
    if any(k.startswith(("transformer.", "query_embed")) for k in fusion):
        raise WeightsError(f"{source} holds Interactron-Rand's supervisor, a DETR decoder over "
                           "the detection tokens, not the paper's GPT; import its detector "
                           "alone with --method detector")
    check_layout(fusion, fusion_layout(sup), source, is_unused)
    for key, v in fusion.items():
        if key.endswith("attn.mask") and not bool((v != 0).all()):
            raise WeightsError(f"{source}: fusion.{key} masks some attention; the paper "
                               "preset's supervisor is bidirectional")
    out = {}
    for key in sup.state_dict():
        name = fusion_name(key)
        if name is not None:
            out[key] = fusion[name]
        elif m := re.match(r"^blocks\.(\d+)\.qkv\.(weight|bias)$", key):
            out[key] = torch.cat([fusion[f"model.blocks.{m[1]}.attn.{p}.{m[2]}"] for p in QKV])
    seq = fusion[POSITIONS][0]
    frame_slots = sup.pos.shape[0]
    out["pos"] = seq[slot_order(sup.frames, sup.image_tokens, sup.det_tokens)]
    if "policy_tokens" in sup.state_dict():
        out["policy_tokens"] = fusion[TOKENS][0] + seq[frame_slots:]
    return out


# --- the import ---------------------------------------------------------------------------
def read_categories(path: str | Path | None, classes: int) -> list[str]:
    """Category names by class index: a JSON list of at most ``classes`` distinct names, else
    generic ``category_0000``... for every class of the detector's head."""
    if path is None:
        return [f"category_{i:04d}" for i in range(classes)]
    fix = f"give a JSON list of at most {classes} distinct names, class k's at index k"
    try:
        names = json.loads(Path(path).read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise WeightsError(f"--vocabulary {path} is unreadable or no JSON "
                           f"({type(exc).__name__}); {fix}") from None
    if (not isinstance(names, list) or not 0 < len(names) <= classes
            or not all(isinstance(n, str) and n for n in names) or len(set(names)) < len(names)):
        raise WeightsError(f"--vocabulary {path} is no list of distinct names; {fix}")
    return names


def imported_config(cfg: Config, method: str, report: Callable[[str], None]) -> Config:
    """``cfg`` with the authors' values where their architecture needs them, each change
    reported in one line."""
    if method != "interactron":
        return cfg
    values: dict[str, dict[str, Any]] = {}
    for s in authors_settings(cfg.collect.depth + 1):
        section, key = s.key.split(".")
        now = getattr(getattr(cfg, section), key)
        if now != s.value:
            report(f"{s.key}: {s.value} (the config has {now}): {s.why}")
        values.setdefault(section, {})[key] = s.value
    return with_values(cfg, values, "the authors' architecture")


def import_weights(path: str | Path, method: str, out: str | Path, cfg: Config,
                   categories: list[str], report: Callable[[str], None] = print) -> Path:
    """Write the checkpoint of ``method`` (a detector, or a method with its detector beside it
    in ``out/detector``) from the file at ``path``; returns the directory ``evaluate`` reads."""
    source, state = str(path), read_state(path)
    cfg = imported_config(cfg, method, report)
    det, model = build_imported(state, method, cfg, len(categories), source, report)
    out = Path(out)
    base = {"categories": categories, "image_size": cfg.sim.image_size, "finished": True,
            "step": 0, "imported_from": {"file": str(path), "sha256": sha256(Path(path)),
                                         "as": method}}
    if model is None:  # a detector (the single-frame method's checkpoint)
        return save_checkpoint(out, det, cfg, base)
    det_dir = save_checkpoint(out / "detector", det, cfg, base)
    meta = {**base, "method": method, "frames": cfg.collect.depth + 1, "train_tasks": 0,
            "detector": str(det_dir), "detector_relative": "detector",
            "detector_sha256": sha256(det_dir / "model.safetensors")}
    return save_checkpoint(out, model, cfg, meta)


def build_imported(state: dict[str, Tensor], method: str, cfg: Config, categories: int,
                   source: str, report: Callable[[str], None] = print) -> tuple[Detector, Any]:
    """The detector and (for a method with a supervisor, else None) the method ``cfg``
    builds, holding the weights of ``state``; every key of ``state`` is loaded, or reported
    as unused (``report``), or the state is refused."""
    from interactron.methods import build_method
    from interactron.models.detr.criterion import build_criterion

    if method not in METHODS:
        raise WeightsError(f"unknown --method {method}; choose one of {', '.join(METHODS)}")
    if method in NOT_IMPORTABLE:
        raise WeightsError(f"{source}: {NOT_IMPORTABLE[method]}")
    if cfg.detector.backbone != "resnet50" or not cfg.detector.num_classes:
        raise WeightsError("the weights fill a DETR-R50 head of a fixed class count; the "
                           f"config has detector.backbone {cfg.detector.backbone} and "
                           f"num_classes {cfg.detector.num_classes}: pass -c configs/paper.yaml")
    prefix = detector_prefix(state, source)
    weights = detector_weights(state, cfg, categories, source)  # checked before any work
    rest = sorted(k for k in state if not k.startswith(prefix))
    if method in ("detector", "single-frame"):
        for group in sorted({k.split(".")[0] for k in rest}):
            keys = [k for k in rest if k.split(".")[0] == group]
            what = keys[0] if len(keys) == 1 else f"{len(keys)} keys under {group}."
            report(f"not imported: {what} (a detector checkpoint holds the detector alone)")
        return loaded_detector(cfg, categories, weights), None
    if not any(k.startswith("fusion.") for k in rest):
        raise WeightsError(f"{source} holds a DETR alone (no fusion.* supervisor); import it "
                           "with --method detector")
    stray = [k for k in rest if not k.startswith(("fusion.", "criterion."))]
    if prefix != "detector." or stray:
        what = stray[0] if stray else f"its DETR is under '{prefix}', not 'detector.'"
        raise WeightsError(f"{source} is no Interactron file ({what}); import a DETR with "
                           "--method detector")
    frames = cfg.collect.depth + 1
    with torch.device("meta"):  # the supervisor's layout, to check the file against
        skeleton = build_method(method, cfg, Detector(cfg.detector, categories,
                                                      cfg.sim.image_size),
                                build_criterion(cfg.detector, categories), frames)
    supervisor = supervisor_weights(split_prefix(state, "fusion."), skeleton.supervisor, source)
    det = loaded_detector(cfg, categories, weights)
    model = build_method(method, cfg, det, build_criterion(cfg.detector, categories), frames)
    model.supervisor.load_state_dict(supervisor)
    for key in rest:
        if not key.startswith("fusion.") or is_unused(key[len("fusion."):]):
            report(f"not imported: {key} (never read by the authors' Interactron forward)")
    return det.eval(), model.eval()


def loaded_detector(cfg: Config, categories: int, weights: dict[str, Tensor]) -> Detector:
    """The config's detector holding ``weights`` (this project's names, checked)."""
    det = Detector(cfg.detector, categories, cfg.sim.image_size)
    det.load_state_dict(weights)
    return det.eval()


NOT_IMPORTABLE = {
    "multi-frame": "their multi-frame heads predict frame 0's classes and boxes themselves "
                   "(logit_decoder: one Linear; box_decoder: hidden 256); the paper preset's "
                   "fuse heads correct the detector's (3 layers, hidden = width): import its "
                   "detector alone with --method detector",
    "interactron-rand": "their Interactron-Rand's supervisor is a DETR decoder over the "
                        "detection tokens, not the paper's GPT: import its detector alone "
                        "with --method detector",
}
