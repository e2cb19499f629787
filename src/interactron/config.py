"""Typed configuration: dataclasses loaded from YAML with strict validation.

A YAML file may name a parent with ``extends: other.yaml`` (resolved relative to the file);
its keys are merged over the parent's, then ``--set section.key=value`` overrides over both.
Unknown keys, values of the wrong type and values out of range fail with one line that names
the key and where it came from (the file, or the ``--set``). ``version`` names the layout of
the sections; files of an older layout are upgraded once by :mod:`interactron.migrate`.
"""

from __future__ import annotations

import dataclasses
import math
import types
import typing
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

import yaml

CONFIG_VERSION = 3  # raised with each change of layout; interactron.migrate upgrades files


# Each field declares its role in its metadata (:func:`fields_of_role` lists them), so that
# what a key, a comparison of runs or an export leaves out is read off the fields themselves
ROLE = "role"
IDENTITY = "identity"  # the default: it changes numbers, so it is part of every stage key
WHERE = {ROLE: "where"}  # paths, threads, logging cadence: changes no number
TEST_TIME = {ROLE: "test_time"}  # read only at evaluation: part of no training key
BASELINE = {ROLE: "baseline"}  # a test-time baseline's knob: read only when it is evaluated
TRAINED_UNDER = "trained_under"  # a test-time field that training reads while this option is on
TRAINED_UNDER_VIEW_PRIOR = {TRAINED_UNDER: "options.view_prior"}
ADDED = "added_at"  # a field added after stages were keyed: the value every earlier run and
# store had, at which it is left out of keys (so adding it moved no finished stage's key)


class ConfigError(ValueError):
    """A configuration problem, phrased as one line that names the key, the file and the fix."""


@dataclass
class SimConfig:
    """The simulator: backend, camera, agent motion and the scene-difficulty knobs."""

    backend: Literal["bullet", "thor"] = "bullet"
    image_size: int = 128  # square frames, pixels
    fov_deg: float = 90.0
    camera_height: float = 1.5  # metres above the floor
    camera_pitch_deg: float = -20.0  # negative looks down
    move_step: float = 0.25  # metres, MoveAhead / MoveBack
    rotate_step_deg: float = 30.0  # RotateLeft / RotateRight
    agent_radius: float = 0.2  # metres, for collisions
    min_box_area: int = 16  # visible pixels an object needs to count as a box
    domain: Literal["default", "alt"] = "default"  # appearance domain (alt = transfer domain)
    world_seed: int = 0  # seeds scene generation (rooms, furniture, object sets)
    n_train_scenes: int = 100
    n_test_scenes: int = 20
    clutter: float = 1.0  # multiplies the number of objects a room holds
    object_scale: float = 1.0  # multiplies every object's real size
    shadows: bool = False  # TinyRenderer shadows (about 2x slower)
    # shared: a category looks the same in every scene; local: each scene draws its own look
    # for each category and has a room type (sim/bullet/looks.py)
    world: Literal["shared", "local"] = field(default="shared", metadata={ADDED: "shared"})
    twin_pairs: int = field(default=0, metadata={ADDED: 0})
    # look-alike category pairs added from pybullet_data's random_urdfs
    extra_categories: int = field(default=0, metadata={ADDED: 0})
    # further categories from random_urdfs, beyond the task vocabulary: the wider vocabulary of a
    # mixed pretraining's other worlds (configs/mixed.yaml)
    detail_pairs: int = field(default=0, metadata={ADDED: 0})  # look-alikes of the first
    # OBJ categories with a small dark cube on one side (sim/bullet/assets.py detail_categories)
    occluders: int = field(default=0, metadata={ADDED: 0})  # half-height partitions a room
    # holds (sim/bullet/scene.py place_partitions), unlabelled: a viewpoint-difficulty knob
    thor_executable: str | None = None  # AI2-THOR local_executable_path, for backend thor


@dataclass
class CollectConfig:
    """What `interactron collect` makes: pretraining frames and tasks with their action trees."""

    depth: int = 4  # actions per task (n); the tree holds every trajectory of this length
    min_objects: int = 3  # a start pose or pretraining frame needs this many visible objects
    start_offset: list[Literal["back", "turn"]] = field(default_factory=list,
                                                        metadata={ADDED: []})
    # a viewpoint-difficulty knob: from the view found with min_objects, the task starts after
    # these moves (back: MoveBack; turn: one rotation to a side drawn per task), so its tree
    # holds the way back; the start must still show one object (data/collect.py offset_start)
    n_pretrain_frames: int = 10000
    n_train_tasks: int = 1000
    n_test_tasks: int = 100
    workers: int = field(default=2, metadata=WHERE)  # processes; 0 = run in this process
    image_format: Literal["png", "jpeg", "webp"] = "jpeg"
    image_quality: int = 92  # for lossy formats
    max_pose_tries: int = 500  # random poses tried before a scene is declared unusable
    pretrain_shard_frames: int = 50  # pretraining frames per shard file
    max_retries: int = 2  # a unit whose rendering raises is retried on a fresh simulator


@dataclass
class DetectorConfig:
    """DETR: plain (paper) or with the convergence remedies the CPU preset needs."""

    backbone: Literal["small", "resnet50"] = "small"
    backbone_channels: list[int] = field(default_factory=lambda: [32, 64, 128, 256])
    dilation: bool = False  # ResNet-50 DC5 (stride 16)
    position: Literal["centre", "detr"] = field(default="centre", metadata={ADDED: "centre"})
    # the encoder's sine grid positions: cell centres (i + ½) / n, or DETR's normalised (i + 1) / n
    # (its checkpoints', configs/paper.yaml)
    d_model: int = 128
    n_heads: int = 8
    enc_layers: int = 2
    dec_layers: int = 3
    ffn_dim: int = 512
    dropout: float = 0.0
    num_queries: int = 20
    num_classes: int = 0  # 0 = the store's categories; the paper used 1235 (LVIS + iTHOR)
    focal: bool = True  # sigmoid focal classification (else softmax + no-object class)
    anchor_queries: bool = True  # learned 4-D anchors + iterative box refinement
    box_refine: bool = True
    encoder_loss: bool = True  # dense Hungarian loss on the encoder tokens
    two_stage: bool = True  # top encoder proposals become the decoder's anchors
    aux_loss: bool = True
    cost_class: float = 2.0
    cost_bbox: float = 5.0
    cost_giou: float = 2.0
    eos_coef: float = 0.1  # no-object weight (softmax classification only)
    max_detections: int = 50


@dataclass
class PretrainConfig:
    """`interactron pretrain`: supervised training of the detector on the pretraining frames."""

    out: str = field(default="runs/cpu/detector", metadata=WHERE)
    iterations: int = 7000
    batch_size: int = 16
    lr: float = 4e-4
    lr_backbone: float = 4e-4
    weight_decay: float = 1e-4
    warmup: int = 200
    grad_clip: float = 0.1
    hflip: float = 0.5  # probability
    scale_jitter: float = 0.2  # zoom in by up to this fraction (random crop, resized back)
    colour_jitter: float = 0.2  # brightness / contrast / saturation amplitude
    threads: int = field(default=2, metadata=WHERE)
    log_every: int = field(default=50, metadata=WHERE)
    eval_every: int = field(default=500, metadata=WHERE)
    checkpoint_every: int = field(default=250, metadata=WHERE)
    mixture: list[str] = field(default_factory=list, metadata={ADDED: []})
    # configs of other worlds whose stores' pretraining frames join the store's (the paper's iTHOR +
    # LVIS): labels in one vocabulary, the store's categories first; detector.num_classes sizes its
    # head (configs/mixed.yaml)


@dataclass
class SupervisorConfig:
    """The supervisor transformer (learned loss, fusion and policy heads); GPT-style, pre-LN."""

    layers: int = 4
    n_heads: int = 8
    width: int = 256  # the paper used 512
    mlp_ratio: int = 4
    dropout: float = 0.0  # the paper used 0.1
    image_pool: int = 2  # image tokens a frame = image_pool²; 0 = every encoder token
    head_layers: int = 3  # linear layers of each head (loss, fusion, policy)
    loss_dim: int = 256  # outputs a detection token gives the learned loss's L2 norm
    head_activation: Literal["gelu", "relu"] = field(default="gelu", metadata={ADDED: "gelu"})
    # between the heads' layers: GELU (the paper), ReLU (the authors' code: DETR's MLP)
    out_proj: bool = field(default=False, metadata={ADDED: False})
    # a bias-free width x width projection after the final norm, read by every head (the authors'
    # GPT ``head``; configs/paper.yaml)
    policy_tokens: int = field(default=0, metadata={ADDED: 0})
    # 0 = one per decision (frames - 1, the paper's n); the authors' code feeds one per frame, the
    # last one's output unused
    policy_in_loss: bool = field(default=False, metadata={ADDED: False})
    # the learned loss's pass holds the policy tokens too (one pass gives both in the authors' code;
    # configs/paper.yaml)
    policy_causal: bool = field(default=True, metadata={ADDED: True})
    # a decision sees only the frames before it (the paper); false: one bidirectional pass, every
    # decision sees every frame (the authors' code)


@dataclass
class TrainConfig:
    """`interactron train`: meta-training (Algorithm 1) and the multi-frame baseline."""

    out: str = field(default="runs/cpu", metadata=WHERE)  # runs go to {out}/{method}/seed{seed}
    detector: str = field(default="runs/cpu/detector", metadata=WHERE)
    # the pretrained detector checkpoint
    epochs: int = 6  # passes over the training tasks
    batch_size: int = 16  # tasks a step
    lr_detector: float = 1e-4  # beta_1 (Adam), for the adapted parameters theta (paper 1e-5)
    lr_supervisor: float = 3e-4  # beta_2 (Adam), for the supervisor phi (paper 1e-4)
    lr_policy: float = 1e-4  # beta_3 (Adam), for the policy tokens and head
    scenes: int = 0  # train on the tasks of the first K training scenes only; 0 = all (a
    # data-scaling study: how the gain on unseen scenes grows with the scenes trained on)
    tasks: int = 0  # train on the store's first K training tasks only; 0 = all (the frames
    # ablation's matched rows: the tasks of a deeper store with fewer tasks, at the usual depth)
    extra_stores: list[str] = field(default_factory=list)  # more training tasks: the
    # training tasks of these stores (same settings; other scenes or world seeds, e.g.
    # configs/cpu_more.yaml) follow the store's own; [] = the store's alone
    warmup: int = 50  # steps of linear warm-up, then linear annealing to 0
    grad_clip: float = 1.0  # gradient-norm clip, each parameter group
    in_domain_frames: Literal["first", "trajectory"] = field(default="trajectory",
                                                             metadata={ADDED: "trajectory"})
    # the in-domain control (methods/in_domain.py) trains θ on frame 0 of each task, or on every
    # frame of the random trajectory it walks (the frames Interactron-Rand trains on)
    explore_per_step: int = 1  # Interactron: trajectories scored per task a step (the first is
    # trained on); more visit the 4^n trajectories of every task in fewer epochs
    average_last: int = 2  # uniform average of the weights after each of the last K epochs
    feature_dtype: Literal["float16", "float32"] = "float16"  # cached encoder outputs
    max_bad_steps: int = 10  # NaN/inf gradients in a row (each step skipped) before giving up
    threads: int = field(default=1, metadata=WHERE)
    log_every: int = field(default=10, metadata=WHERE)  # steps
    eval_every: int = field(default=2, metadata=WHERE)
    # epochs; test metrics are logged for the curve, never used to select
    checkpoint_every: int = field(default=50, metadata=WHERE)  # steps


@dataclass
class AdaptConfig:
    """Adaptation: the inner step (which meta-training also takes) and the episode it adapts
    on. The hand-designed baselines have sections of their own (``pseudo_label``, ``tent``,
    ``view_teacher``)."""

    theta: Literal["decoder_and_heads", "decoder_and_class_head",
                   "decoder_and_heads_no_in_proj"] = "decoder_and_class_head"
    # θ: the decoder and every head (paper), or without the box head and query / anchor
    # parameters, whose sharp curvature caps a single SGD step (the inner_step experiment), or
    # all but the attention in-projections (the authors' code never adapts those)
    alpha: float = 0.03  # inner SGD step size (paper 1e-3, for all of the decoder + heads)
    at_test: bool = field(default=True, metadata=TEST_TIME)
    # false: Interactron follows its policy but skips the inner step (the paper's "no train at test"
    # ablation, Table 3)
    repeat_first_frame: bool = False  # ablation (paper Table 5): every trajectory is n + 1
    # copies of frame 0, in training and at test


# the step sizes of the three baselines: the best of a grid on 200 training tasks, or on the
# validation scenes (the test_time_step experiment; configs/cpu_val.yaml)
@dataclass
class PseudoLabelConfig:
    """The pseudo-label baseline (methods/pseudo_label.py): multi-frame's own confident
    frame-0 detections as labels of one step of the adapted parameters."""

    threshold: float = 0.5  # detections at least this confident are labels
    lr: float = 0.001  # the step size


@dataclass
class TentConfig:
    """TENT (methods/tent.py): one entropy step of the decoder's LayerNorm affines."""

    lr: float = 0.1  # the step size


@dataclass
class ViewTeacherConfig:
    """The view teacher (methods/view_teacher.py), whose loss the view prior
    (``options.view_prior``) also adds to the inner step: then its labelling is trained on."""

    threshold: float = field(default=0.5, metadata=TRAINED_UNDER_VIEW_PRIOR)  # detections this
    # confident vouch for a class
    floor: float = field(default=0.1, metadata=TRAINED_UNDER_VIEW_PRIOR)  # ... mapped to frame
    # 0's best query for it if it scores this
    background: float = field(default=0.0, metadata=TRAINED_UNDER_VIEW_PRIOR)  # weight of the
    # push of every other query towards background
    lr: float = 0.003  # the step size


@dataclass
class OptionsConfig:
    """Named departures from the paper's Algorithm 1, each overriding one hook of it
    (src/interactron/options/). The defaults are the paper's but for the last two, whose
    defaults keep the form every earlier run was trained with (configs/paper.yaml sets the
    paper's). The authors' code has theta_frame, theta_first_order, inner_clip and
    policy_trains_trunk; trajectory_cost=reach and view_prior measured better than the paper's
    form on the validation scenes; outer_loss=batch_mean is DETR's batch normalisation."""

    theta_frame: Literal["first", "random"] = "first"  # θ's outer loss: on f₀ (paper) or on a
    # random frame of the trajectory (the authors' code)
    theta_first_order: bool = False  # θ's outer gradient without the term through the inner
    # step (the authors' code); φ's stays second order, or the learned loss gets none
    inner_clip: float = 0.0  # clip each element of the inner step α·g to ±this (the authors'
    # code); 0 = off (paper)
    trajectory_cost: Literal["ifga", "adapted_loss", "reach"] = "ifga"  # what the policy
    # imitates: the lowest IFGA (paper), the lowest adapted frame-0 loss (the authors' code),
    # or the most of the detector's frame-0 misses reached (options/reach.py: every cost is
    # known from the trees' labels before training)
    view_prior: float = 0.0  # weight of the view teacher's loss added to the learned loss of
    # the inner step, in training and at test; 0 = the learned loss alone (paper). At
    # view_teacher.lr / adapt.alpha the step holds the view teacher's own step
    policy_trains_trunk: bool = field(default=True, metadata={ADDED: True})
    # L_pol's gradient also trains the supervisor's shared trunk (embeddings, positions, blocks,
    # final norm) beside the policy's tokens and head: one gradient of L_det + L_pol (the authors'
    # code); false: line 15 steps φ on L_det alone and line 16 ρ (policy tokens + head) on L_pol
    # alone (paper)
    outer_loss: Literal["batch_mean", "task_sum"] = field(default="batch_mean",
                                                          metadata={ADDED: "batch_mean"})
    # the outer losses of a batch: divided by its box count, each task weighing by its boxes (DETR's
    # batch normalisation), or Σᵢ of each task's own DETR loss (paper, and the authors' code)


@dataclass
class Config:
    """Top-level configuration; later stages add their own sections."""

    seed: int = 0
    store: str = field(default="data/cpu", metadata=WHERE)  # where the collected store lives
    sim: SimConfig = field(default_factory=SimConfig)
    collect: CollectConfig = field(default_factory=CollectConfig)
    detector: DetectorConfig = field(default_factory=DetectorConfig)
    pretrain: PretrainConfig = field(default_factory=PretrainConfig)
    supervisor: SupervisorConfig = field(default_factory=SupervisorConfig)
    train: TrainConfig = field(default_factory=TrainConfig)
    adapt: AdaptConfig = field(default_factory=AdaptConfig)
    pseudo_label: PseudoLabelConfig = field(default_factory=PseudoLabelConfig, metadata=BASELINE)
    tent: TentConfig = field(default_factory=TentConfig, metadata=BASELINE)
    view_teacher: ViewTeacherConfig = field(default_factory=ViewTeacherConfig, metadata=BASELINE)
    options: OptionsConfig = field(default_factory=OptionsConfig)
    version: int = CONFIG_VERSION  # the layout of these sections (interactron.migrate)

    def to_dict(self) -> dict[str, Any]:
        """Plain-data form, suitable for YAML/JSON and for hashing."""
        return dataclasses.asdict(self)


def _type_name(tp: Any) -> str:
    return getattr(tp, "__name__", str(tp)).replace("typing.", "")


def _coerce(value: Any, tp: Any, where: str, source: str) -> Any:
    """Check ``value`` against the annotation ``tp``; return it (ints accepted for floats)."""
    origin = typing.get_origin(tp)
    if dataclasses.is_dataclass(tp):
        if not isinstance(value, dict):
            raise ConfigError(f"{source}: '{where}' must be a mapping of {_type_name(tp)} fields")
        return build(tp, value, source, prefix=where + ".")
    if origin is Literal:
        allowed = typing.get_args(tp)
        if value not in allowed:
            raise ConfigError(
                f"{source}: '{where}' is {value!r}; choose one of {', '.join(map(str, allowed))}"
            )
        return value
    if origin in (typing.Union, types.UnionType):
        args = typing.get_args(tp)
        if value is None and type(None) in args:
            return None
        errors = []
        for arg in args:
            if arg is type(None):
                continue
            try:
                return _coerce(value, arg, where, source)
            except ConfigError as exc:
                errors.append(str(exc))
        raise ConfigError(errors[0])
    if origin in (list, tuple):
        (item_tp, *_) = typing.get_args(tp) or (Any,)
        if not isinstance(value, list | tuple):
            raise ConfigError(f"{source}: '{where}' must be a list, got {value!r}")
        return origin(_coerce(v, item_tp, f"{where}[{i}]", source) for i, v in enumerate(value))
    if tp is Any:
        return value
    if tp is float and isinstance(value, int) and not isinstance(value, bool):
        return float(value)
    if tp is float and isinstance(value, str):  # YAML reads 1e-3 (no dot) as a string
        try:
            return float(value)
        except ValueError:
            pass
    if tp in (int, float) and isinstance(value, bool):
        raise ConfigError(f"{source}: '{where}' must be {tp.__name__}, got {value!r}")
    if not isinstance(value, tp):
        raise ConfigError(
            f"{source}: '{where}' must be {_type_name(tp)}, got {type(value).__name__} {value!r}"
        )
    return value


def build(cls: type, data: dict[str, Any], source: str = "<dict>", prefix: str = "") -> Any:
    """Construct dataclass ``cls`` from ``data``, refusing unknown keys and wrong types."""
    hints = typing.get_type_hints(cls)
    names = {f.name for f in dataclasses.fields(cls)}
    for key in data:
        if key not in names:
            raise ConfigError(
                f"{source}: unknown key '{prefix}{key}'; known keys here: "
                + ", ".join(sorted(names))
            )
    kwargs = {k: _coerce(v, hints[k], prefix + k, source) for k, v in data.items()}
    return cls(**kwargs)


def _merge(base: dict[str, Any], over: dict[str, Any]) -> dict[str, Any]:
    out = dict(base)
    for k, v in over.items():
        out[k] = _merge(out[k], v) if isinstance(v, dict) and isinstance(out.get(k), dict) else v
    return out


def _read_yaml(path: Path, seen: tuple[Path, ...] = ()) -> dict[str, Any]:
    if not path.is_file():
        raise ConfigError(f"config file {path} does not exist; pass an existing YAML file")
    if path.resolve() in seen:
        raise ConfigError(f"{path}: 'extends' forms a cycle")
    try:
        data = yaml.safe_load(path.read_bytes().decode("utf-8")) or {}
    except UnicodeDecodeError as exc:
        raise ConfigError(f"{path}: not UTF-8 text (byte {exc.start}); save it as UTF-8") from None
    except yaml.YAMLError as exc:
        raise ConfigError(f"{path}: not valid YAML ({str(exc).splitlines()[0]})") from None
    except OSError as exc:
        raise ConfigError(f"{path}: cannot be read ({exc.strerror or exc})") from None
    if not isinstance(data, dict):
        raise ConfigError(f"{path}: the top level must be a mapping of sections")
    parent = data.pop("extends", None)
    if parent is not None and not isinstance(parent, str):
        raise ConfigError(f"{path}: 'extends' must name a YAML file, got {parent!r}")
    if parent is not None:
        base = _read_yaml(path.parent / parent, (*seen, path.resolve()))
        data = _merge(base, data)
    return data


def parse_override(text: str) -> dict[str, Any]:
    """Turn ``'collect.depth=2'`` into ``{'collect': {'depth': 2}}`` (value parsed as YAML)."""
    if "=" not in text:
        raise ConfigError(f"--set {text} must look like section.key=value")
    key, raw = text.split("=", 1)
    try:
        value = yaml.safe_load(raw) if raw else None
    except yaml.YAMLError as exc:
        raise ConfigError(f"--set {text}: the value is not valid YAML "
                          f"({str(exc).splitlines()[0]}); fix it, or quote a text value"
                          ) from None
    if not key.strip() or any(not part for part in key.strip().split(".")):
        raise ConfigError(f"--set {text} must look like section.key=value")
    out: dict[str, Any] = {}
    node = out
    parts = key.strip().split(".")
    for part in parts[:-1]:
        node = node.setdefault(part, {})
    node[parts[-1]] = value
    return out


def first_difference(a: Any, b: Any, prefix: str = "", names: tuple[str, str] = (
        "the store", "the config"), ignore: tuple[str, ...] = ()) -> str | None:
    """The first key (dotted, in sorted order) where nested dicts ``a`` and ``b`` differ, as
    'KEY is A in NAMES[0] but B in NAMES[1]'; None if they agree outside ``ignore``."""
    if isinstance(a, dict) and isinstance(b, dict):
        for key in sorted(set(a) | set(b)):
            if f"{prefix}{key}" in ignore:
                continue
            diff = first_difference(a.get(key), b.get(key), f"{prefix}{key}.", names, ignore)
            if diff:
                return diff
        return None
    return None if a == b else f"{prefix[:-1]} is {a!r} in {names[0]} but {b!r} in {names[1]}"


def _fields(cls: type, prefix: str = "", role: str = IDENTITY
            ) -> list[tuple[str, dataclasses.Field, str]]:
    """(dotted name, field, role) of every leaf field of ``cls``, in declaration order; a leaf
    without a role of its own has its section's (a section field's ``role``), else identity."""
    hints = typing.get_type_hints(cls)
    out = []
    for f in dataclasses.fields(cls):
        own = f.metadata.get(ROLE, role)
        if dataclasses.is_dataclass(hints[f.name]):
            out += _fields(hints[f.name], f"{prefix}{f.name}.", own)
        else:
            out.append((prefix + f.name, f, own))
    return out


def fields_of_role(role: str) -> tuple[str, ...]:
    """The dotted names of the config fields of ``role`` (``identity``, ``where``,
    ``test_time``, ``baseline``), as their metadata declares it."""
    return tuple(name for name, _, own in _fields(Config) if own == role)


def added_at() -> dict[str, Any]:
    """Dotted name -> the value every run and store had before the field was added (its
    metadata's :data:`ADDED`), for the fields added after stages were keyed."""
    return {name: f.metadata[ADDED] for name, f, _ in _fields(Config) if ADDED in f.metadata}


def trained_under() -> dict[str, str]:
    """Dotted name of a test-time field -> the option under which training reads it too."""
    return {name: f.metadata[TRAINED_UNDER] for name, f, _ in _fields(Config)
            if TRAINED_UNDER in f.metadata}


def value_at(cfg: Config, dotted: str) -> Any:
    """The value of the field ``dotted`` (``section.key``, or a top-level key) of ``cfg``."""
    node: Any = cfg
    for part in dotted.split("."):
        node = getattr(node, part)
    return node


# where things go, how often to log and check, threads: nothing a result depends on
WHERE_AND_HOW_OFTEN = fields_of_role("where")
BASELINE_SECTIONS = tuple(f.name for f in dataclasses.fields(Config)
                          if f.metadata.get(ROLE) == "baseline")
# layout 2's place of each baseline knob layout 3 gave a section of its own (interactron.migrate
# moves them; stage keys keep the layout-2 names, so no finished stage's key moved)
LAYOUT_2_PLACE = {"pseudo_label.threshold": "adapt.pseudo_threshold",
                  "pseudo_label.lr": "adapt.pseudo_lr", "tent.lr": "adapt.tent_lr",
                  "view_teacher.threshold": "adapt.view_threshold",
                  "view_teacher.floor": "adapt.view_floor",
                  "view_teacher.background": "adapt.view_background",
                  "view_teacher.lr": "adapt.view_lr"}


def with_where_of(cfg: Config, other: Config) -> Config:
    """``cfg`` with ``other``'s values of :data:`WHERE_AND_HOW_OFTEN` (paths, threads,
    cadence): a run made elsewhere, named as if made by ``other``'s config (what it computes
    is unchanged)."""
    data, theirs = cfg.to_dict(), other.to_dict()
    for dotted in WHERE_AND_HOW_OFTEN:
        *parents, leaf = dotted.split(".")
        mine, src = data, theirs
        for p in parents:
            mine, src = mine[p], src[p]
        mine[leaf] = src[leaf]
    return build(Config, data, "with_where_of")


def feature_grid(cfg: Config) -> int:
    """Side of the detector's token grid: the image size halved (rounding up) once per
    stride-2 layer of the backbone (the small one: one per stage, ``2 ** len(channels)``;
    ResNet-50: stride 32, or 16 with ``dilation``)."""
    d = cfg.detector
    stride = 2 ** len(d.backbone_channels) if d.backbone == "small" else 16 if d.dilation else 32
    grid = cfg.sim.image_size
    for _ in range(stride.bit_length() - 1):
        grid = -(-grid // 2)
    return grid


def _non_finite(node: Any, prefix: str = "") -> str | None:
    """The first float field of ``node`` (a dataclass) that is NaN or infinite."""
    for f in dataclasses.fields(node):
        value = getattr(node, f.name)
        if dataclasses.is_dataclass(value):
            found = _non_finite(value, f"{prefix}{f.name}.")
            if found:
                return found
        elif isinstance(value, float) and not math.isfinite(value):
            return f"{prefix}{f.name} is {value}; it must be a finite number"
    return None


# sanity bounds: far above any preset, below what would exhaust memory instead of failing
MAX_SEED = 2**31 - 1
MAX_IMAGE = 2048  # pixels a side (the paper: 300)
MAX_WIDTH = 8192  # channels, model widths
MAX_LAYERS = 64
MAX_THREADS = 1024  # threads, worker processes
MAX_COUNT = 100_000  # scenes, batch sizes (collect counts: ten times this)
MAX_RATE = 100.0  # step sizes, learning rates (the presets': <= 0.1)
MAX_WEIGHT = 1e4  # loss weights, matching costs, clips, weight decay
MAX_METRES = 10.0  # camera height, motion step, agent radius (a room is a few metres)
MAX_STEPS = 10**7  # iterations, epochs, warm-ups, cadences (the paper's: 300k iterations)
MAX_BYTES = 2**31  # what one tensor a config's sizes ask for may take (an attention, a batch)


def _checks(cfg: Config) -> list[tuple[bool, str]]:
    """(holds, what to do otherwise) for every range and cross-field rule of every section."""
    s, c, d, p, u, t, a, o = (cfg.sim, cfg.collect, cfg.detector, cfg.pretrain,
                              cfg.supervisor, cfg.train, cfg.adapt, cfg.options)
    pl, v = cfg.pseudo_label, cfg.view_teacher
    grid = feature_grid(cfg) if d.backbone_channels else 0
    tree = 4 ** min(c.depth, 10)  # a depth's trajectories, bounded: each rule is computed
    return [
        (bool(cfg.store), "store must name a directory"),
        (0 <= cfg.seed <= MAX_SEED, f"seed must lie in 0..{MAX_SEED}"),
        # sim
        (16 <= s.image_size <= MAX_IMAGE, f"sim.image_size must lie in 16..{MAX_IMAGE} (pixels)"),
        (0 <= s.world_seed <= MAX_SEED, f"sim.world_seed must lie in 0..{MAX_SEED}"),
        (0 < s.fov_deg < 170, "sim.fov_deg must lie in (0, 170)"),
        (-90 < s.camera_pitch_deg < 90, "sim.camera_pitch_deg must lie in (-90, 90)"),
        (s.camera_height > 0 and s.move_step > 0 and s.agent_radius > 0,
         "sim.camera_height, sim.move_step and sim.agent_radius must be > 0"),
        (0 < s.rotate_step_deg < 360, "sim.rotate_step_deg must lie in (0, 360)"),
        (1 <= s.n_train_scenes <= MAX_COUNT and 1 <= s.n_test_scenes <= MAX_COUNT,
         f"sim.n_train_scenes and sim.n_test_scenes must lie in 1..{MAX_COUNT}"),
        (s.min_box_area >= 1, "sim.min_box_area must be >= 1"),
        (0 < s.clutter <= 20 and 0 < s.object_scale <= 10,
         "sim.clutter must lie in (0, 20] and sim.object_scale in (0, 10]"),
        (0 <= s.twin_pairs <= 500, "sim.twin_pairs must lie in 0..500"),
        (0 <= s.extra_categories <= 500, "sim.extra_categories must lie in 0..500"),
        (0 <= s.occluders <= 20, "sim.occluders must lie in 0..20"),
        (0 <= s.detail_pairs <= 14, "sim.detail_pairs must lie in 0..14 (the OBJ categories)"),
        (s.backend == "bullet" or (s.world == "shared" and s.twin_pairs == s.extra_categories
                                   == s.occluders == s.detail_pairs == 0),
         "sim.world, sim.twin_pairs, sim.extra_categories, sim.detail_pairs and sim.occluders "
         "are the embedded simulator's; "
         "leave them at their defaults with backend thor"),
        # collect
        (1 <= c.depth <= 10, "collect.depth must lie in 1..10"),
        (c.min_objects >= 0, "collect.min_objects must be >= 0"),
        (len(c.start_offset) <= c.depth, "collect.start_offset must be no longer than "
         "collect.depth, or the tree cannot hold the way back to the view it left"),
        (0 <= c.workers <= MAX_THREADS, f"collect.workers must lie in 0..{MAX_THREADS}"),
        (c.max_pose_tries >= 1, "collect.max_pose_tries must be >= 1"),
        (c.max_retries >= 0, "collect.max_retries must be >= 0"),
        (c.pretrain_shard_frames >= 1, "collect.pretrain_shard_frames must be >= 1"),
        (1 <= c.image_quality <= 100, "collect.image_quality must lie in 1..100"),
        (min(c.n_pretrain_frames, c.n_train_tasks, c.n_test_tasks) >= 0
         and max(c.n_pretrain_frames, c.n_train_tasks, c.n_test_tasks) <= 10 * MAX_COUNT,
         f"collect.n_pretrain_frames, n_train_tasks and n_test_tasks must lie in "
         f"0..{10 * MAX_COUNT}"),
        # detector
        (1 <= len(d.backbone_channels) <= 8 and min(d.backbone_channels, default=0) >= 1
         and max(d.backbone_channels, default=0) <= MAX_WIDTH,
         f"detector.backbone_channels must list 1..8 channel counts in 1..{MAX_WIDTH}"),
        (d.n_heads >= 1 and d.d_model % 4 == 0 and d.d_model % d.n_heads == 0,
         f"detector.d_model ({d.d_model}) must be a multiple of 4 (sine positions) and of "
         f"detector.n_heads ({d.n_heads})"),
        (d.d_model <= MAX_WIDTH and d.ffn_dim <= 16 * MAX_WIDTH,
         f"detector.d_model must be <= {MAX_WIDTH} and detector.ffn_dim <= {16 * MAX_WIDTH}"),
        (0 <= d.enc_layers <= MAX_LAYERS and 1 <= d.dec_layers <= MAX_LAYERS,
         f"detector.enc_layers must lie in 0..{MAX_LAYERS} and detector.dec_layers in "
         f"1..{MAX_LAYERS}"),
        (d.ffn_dim >= 1 and 1 <= d.num_queries <= 10000 and 1 <= d.max_detections <= 10000,
         "detector.ffn_dim must be >= 1, num_queries and max_detections in 1..10000"),
        (0 <= d.dropout < 1, "detector.dropout must lie in [0, 1)"),
        (0 <= d.num_classes <= 100000,
         "detector.num_classes must lie in 0..100000 (0: the store's categories)"),
        (min(d.cost_class, d.cost_bbox, d.cost_giou) >= 0 and 0 < d.eos_coef <= 1,
         "detector costs must be >= 0 and detector.eos_coef in (0, 1]"),
        # pretrain
        (p.iterations >= 1 and 1 <= p.batch_size <= MAX_COUNT, "pretrain.iterations must be "
         f">= 1 and pretrain.batch_size in 1..{MAX_COUNT}"),
        (p.lr > 0 and p.lr_backbone >= 0 and p.weight_decay >= 0 and p.grad_clip > 0,
         "pretrain.lr and grad_clip must be > 0, lr_backbone and weight_decay >= 0"),
        (p.warmup >= 0, "pretrain.warmup must be >= 0"),
        (0 <= p.hflip <= 1 and 0 <= p.scale_jitter < 1 and 0 <= p.colour_jitter <= 1,
         "pretrain.hflip and colour_jitter must lie in [0, 1], scale_jitter in [0, 1)"),
        (min(p.threads, p.log_every, p.eval_every, p.checkpoint_every) >= 1,
         "pretrain.threads, log_every, eval_every and checkpoint_every must be >= 1"),
        (p.threads <= MAX_THREADS and t.threads <= MAX_THREADS,
         f"pretrain.threads and train.threads must be <= {MAX_THREADS}"),
        # supervisor
        (u.layers >= 1 and u.n_heads >= 1 and u.width % u.n_heads == 0,
         f"supervisor.width ({u.width}) must be a multiple of supervisor.n_heads "
         f"({u.n_heads}), with >= 1 layer"),
        (u.layers <= MAX_LAYERS and u.width <= MAX_WIDTH and u.loss_dim <= 16 * MAX_WIDTH,
         f"supervisor.layers must be <= {MAX_LAYERS}, width <= {MAX_WIDTH} and loss_dim <= "
         f"{16 * MAX_WIDTH}"),
        (1 <= u.mlp_ratio <= 16 and 1 <= u.head_layers <= MAX_LAYERS and u.loss_dim >= 1,
         f"supervisor.mlp_ratio must lie in 1..16, head_layers in 1..{MAX_LAYERS} and "
         "loss_dim >= 1"),
        (0 <= u.dropout < 1, "supervisor.dropout must lie in [0, 1)"),
        (u.policy_tokens == 0 or c.depth <= u.policy_tokens <= c.depth + 1,
         f"supervisor.policy_tokens must be 0 (one per decision), {c.depth} or {c.depth + 1} "
         f"(one per frame) for collect.depth {c.depth}"),
        (0 <= u.image_pool <= grid, f"supervisor.image_pool must lie in 0..{grid} (the "
         f"detector's {grid}x{grid} token grid at {s.image_size} px; 0 = every token)"),
        # train
        (t.epochs >= 1 and t.batch_size >= 1, "train.epochs and train.batch_size must be >= 1"),
        (t.batch_size <= MAX_COUNT and t.explore_per_step <= tree,
         f"train.batch_size must be <= {MAX_COUNT} and train.explore_per_step <= "
         f"{tree} (the trajectories of a depth-{c.depth} tree)"),
        (min(t.lr_detector, t.lr_supervisor, t.lr_policy) >= 0 and t.grad_clip > 0,
         "train learning rates must be >= 0 and train.grad_clip > 0"),
        (not t.extra_stores or t.scenes == t.tasks == 0,
         "train.scenes and train.tasks select tasks of the store alone; set both to 0 to "
         "train with train.extra_stores"),
        (min(t.warmup, t.average_last, t.eval_every, t.scenes, t.tasks) >= 0,
         "train.warmup, average_last, eval_every, scenes and tasks must be >= 0"),
        (min(t.explore_per_step, t.max_bad_steps, t.threads, t.log_every,
             t.checkpoint_every) >= 1,
         "train.explore_per_step, max_bad_steps, threads, log_every and checkpoint_every "
         "must be >= 1"),
        # adapt and the test-time baselines
        (a.alpha >= 0, "adapt.alpha must be >= 0"),
        (0 <= pl.threshold <= 1, "pseudo_label.threshold must lie in [0, 1]"),
        (pl.lr >= 0 and cfg.tent.lr >= 0, "pseudo_label.lr and tent.lr must be >= 0"),
        (0 <= v.threshold <= 1 and 0 <= v.floor <= 1,
         "view_teacher.threshold and view_teacher.floor must lie in [0, 1]"),
        (v.background >= 0 and v.lr >= 0,
         "view_teacher.background and view_teacher.lr must be >= 0"),
        # options
        (o.inner_clip >= 0 and o.view_prior >= 0,
         "options.inner_clip and options.view_prior must be >= 0"),
        (cfg.version == CONFIG_VERSION, f"version {cfg.version} is not this interactron's "
         f"config layout ({CONFIG_VERSION}); " + (
             "upgrade the file with `interactron migrate PATH`" if cfg.version < CONFIG_VERSION
             else "it is a newer interactron's: use that interactron")),
    ]


def _at_most(node: Any, section: str, names: tuple[str, ...], high: float, what: str
             ) -> tuple[bool, str]:
    """The rule that each field ``names`` of ``node`` is <= ``high``; its message names the
    first one above it, with its value."""
    name = next((n for n in names if getattr(node, n) > high), names[0])
    return (getattr(node, name) <= high,
            f"{section}.{name} is {getattr(node, name):g}; it must be <= {high:g} ({what})")


def _bounds(cfg: Config) -> list[tuple[bool, str]]:
    """The upper bound of every numeric field :func:`_checks` leaves open: a value no run
    could use is refused up front, not met later as a NaN score or a loop without end."""
    s, c, d, p, t, a, o = (cfg.sim, cfg.collect, cfg.detector, cfg.pretrain, cfg.train,
                           cfg.adapt, cfg.options)
    steps = ("log_every", "eval_every", "checkpoint_every")
    return [
        _at_most(s, "sim", ("camera_height", "move_step", "agent_radius"), MAX_METRES,
                 "metres"),
        (s.min_box_area <= s.image_size ** 2, f"sim.min_box_area must lie in "
         f"1..{s.image_size ** 2} (the pixels of a {s.image_size} px frame)"),
        _at_most(c, "collect", ("min_objects", "max_retries"), 1000, "objects, retries"),
        _at_most(c, "collect", ("max_pose_tries", "pretrain_shard_frames"), 10 * MAX_COUNT,
                 "tries, frames"),
        _at_most(d, "detector", ("cost_class", "cost_bbox", "cost_giou"), MAX_WEIGHT,
                 "a matching cost's weight"),
        _at_most(p, "pretrain", ("lr", "lr_backbone"), MAX_RATE, "a learning rate"),
        _at_most(p, "pretrain", ("weight_decay", "grad_clip"), MAX_WEIGHT,
                 "a decay, a gradient norm"),
        _at_most(p, "pretrain", ("iterations", "warmup", *steps), MAX_STEPS, "steps"),
        _at_most(t, "train", ("lr_detector", "lr_supervisor", "lr_policy"), MAX_RATE,
                 "a learning rate"),
        _at_most(t, "train", ("grad_clip",), MAX_WEIGHT, "a gradient norm"),
        _at_most(t, "train", ("epochs", "warmup", "average_last", "max_bad_steps", *steps),
                 MAX_STEPS, "steps or epochs"),
        _at_most(t, "train", ("scenes", "tasks"), 10 * MAX_COUNT, "scenes, tasks"),
        *(_at_most(node, section, ("alpha" if section == "adapt" else "lr",), MAX_RATE,
                   "a step size; the presets' are <= 0.1")
          for section, node in (("adapt", a), ("pseudo_label", cfg.pseudo_label),
                                ("tent", cfg.tent), ("view_teacher", cfg.view_teacher))),
        _at_most(cfg.view_teacher, "view_teacher", ("background",), MAX_WEIGHT,
                 "a loss weight"),
        _at_most(o, "options", ("inner_clip", "view_prior"), MAX_WEIGHT,
                 "a clip, a loss weight"),
    ]


def _allocations(cfg: Config) -> list[tuple[bool, str]]:
    """What a config's sizes ask for at once, refused with the figure above
    :data:`MAX_BYTES`: the encoder's and the supervisor's attention, a pretraining batch
    (one larger than the store's frames, which would repeat them, is refused by pretrain, which
    knows the frames of its store and mixture)."""
    s, c, d, p, u = cfg.sim, cfg.collect, cfg.detector, cfg.pretrain, cfg.supervisor
    grid = feature_grid(cfg)
    tokens = grid * grid
    encoder = 4 * d.n_heads * tokens ** 2 if d.enc_layers else 0
    frame = u.image_pool ** 2 if u.image_pool else tokens
    task = (c.depth + 1) * frame  # the supervisor's image tokens: every frame of a trajectory
    supervisor = 4 * u.n_heads * task ** 2
    batch = 4 * 3 * s.image_size ** 2 * p.batch_size
    most = f"above {MAX_BYTES / 1e9:.1f} GB"
    return [
        (encoder <= MAX_BYTES, f"the detector's encoder attends over {tokens} tokens ({grid}x"
         f"{grid} at {s.image_size} px): {encoder / 1e9:.1f} GB an image with detector.n_heads "
         f"{d.n_heads}, {most}; lower sim.image_size"),
        (supervisor <= MAX_BYTES, f"the supervisor attends over {task} image tokens "
         f"({c.depth + 1} frames of {frame}): {supervisor / 1e9:.1f} GB a task with "
         f"supervisor.n_heads {u.n_heads}, {most}; set supervisor.image_pool"),
        (batch <= MAX_BYTES, f"a pretraining batch of {p.batch_size} frames of {s.image_size} "
         f"px takes {batch / 1e9:.1f} GB, {most}; lower pretrain.batch_size"),
    ]


def validate(cfg: Config, source: str) -> Config:
    """Every section's ranges and cross-field rules that types alone cannot express; each
    set of rules is computed once the one before holds (the sizes only once in range)."""
    bad = _non_finite(cfg)
    if bad:
        raise ConfigError(f"{source}: {bad}")
    for rules in (_checks, _bounds, _allocations):
        for ok, message in rules(cfg):
            if not ok:
                raise ConfigError(f"{source}: {message}")
    return cfg


def load_config(path: str | Path | None = None, overrides: list[str] | None = None) -> Config:
    """Load a YAML config (defaults when ``path`` is None), then apply ``key=value`` overrides;
    a bad key or value is blamed on the file or on the ``--set`` that brought it."""
    source = str(path) if path is not None else "<defaults>"
    data = _read_yaml(Path(path)) if path is not None else {}
    version = data.get("version")  # a file without one is read as of this layout
    if isinstance(version, int) and version < CONFIG_VERSION:  # before its keys are checked
        raise ConfigError(f"{source} was written in an older layout (version {version}, this "
                          f"interactron reads {CONFIG_VERSION}); run `interactron migrate "
                          f"{source}`")
    return _overridden(data, overrides or [], source)


def with_overrides(cfg: Config, overrides: list[str], source: str) -> Config:
    """``cfg`` (a checkpoint's, say) with ``--set`` lines applied, checked as
    :func:`load_config` checks them: a bad key or value is blamed on its ``--set``, a rule
    ``cfg`` breaks alone on ``source``."""
    return _overridden(cfg.to_dict(), overrides, source)


def with_values(cfg: Config, values: dict[str, Any], source: str) -> Config:
    """``cfg`` with ``values`` (sections of keys, as a YAML file holds them) merged over it,
    built and validated as a loaded config is: unknown keys, types, choices and ranges."""
    return validate(build(Config, _merge(cfg.to_dict(), values), source), source)


def _overridden(data: dict[str, Any], overrides: list[str], source: str) -> Config:
    """The config of ``data`` (from ``source``) with ``overrides`` applied, validated."""
    base = build(Config, data, source)
    merged = data
    for text in overrides:
        merged = _merge(merged, parse_override(text))
        build(Config, merged, f"--set {text}")
    cfg = build(Config, merged, source)
    try:
        return validate(cfg, source)
    except ConfigError:
        if not overrides or _fails(base):
            raise
    merged = data
    for text in overrides:  # blame the first --set after which a rule breaks
        merged = _merge(merged, parse_override(text))
        if _fails(build(Config, merged, f"--set {text}")):
            break
    return validate(cfg, f"--set {text}")


def _fails(cfg: Config) -> bool:
    try:
        validate(cfg, "")
    except ConfigError:
        return True
    return False
