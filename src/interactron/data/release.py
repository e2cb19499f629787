"""`interactron import-release`: the authors' released data (their ``data.tar.gz``) as a store.

The release, as it unpacks::

    annotations/interactron_v1_train.json    {"data": [task, ...], "metadata": {...}}
    annotations/interactron_v1_test.json
    train/SCENE_NAME/STATE.jpg               one 300x300 frame per state of a task
    test/SCENE_NAME/STATE.jpg

A task is ``{"scene_name": "FloorPlan12_00003", "root": STATE, "state_table": {STATE: state}}``
with states named ``pos=[x,y,z]_rot=[Ndeg]``; a state holds its pose (``pos``, ``rot``, ``hor``,
``stand``), ``detections`` (object id -> ``category_id``, ``bbox`` as x, y, w, h pixels) and
``actions`` (action name -> next state; empty at full depth). ``metadata`` names the actions,
``max_steps`` (the tree depth) and ``rotation_angle``.

The mapping onto the store (:mod:`interactron.data.store`, written by its own writers):

- a task becomes one task file: the states reachable from ``root`` within ``max_steps``
  actions, breadth first in the order MoveAhead, MoveBack, RotateLeft, RotateRight (theirs
  and ours), state 0 the root; a move whose next state is the state itself was blocked
  (``success`` false), as in :func:`interactron.data.tree.build_tree`. The state names are
  kept (``state_names``), and the scene name, root and FloorPlan number (``scene``) as
  attributes. The splits stay the release's.
- category ids: the store's category index of an object *is* its ``category_id`` (an index
  into the release's 1,235-name vocabulary), so a detector trained on the store predicts
  label ``category_id`` and its COCO ground truth (category id = index + 1) uses
  ``category_id + 1``: the label the authors' readers give their model. The names are those
  of ``--vocabulary`` (a JSON list, index = ``category_id``), else generic ``category_0000``...
  The evaluated subset (the paper scores the iTHOR classes alone) is the categories that occur
  in the release's annotations: the COCO files list only those, so COCO scores only those.
- boxes are read as x, y, w, h (x1 = x + w), as their readers do; an area is the box's.
  Frames are decoded and written in ``collect.image_format``; where ``sim.image_size`` differs
  from the release's 300 px they are resized (bilinear) and their boxes scaled.
- the store's config (``config.yaml`` in it, listed in the manifest) is the given config with
  what the release decides: ``sim.backend`` thor, ``sim.rotate_step_deg``, ``sim.move_step``
  (their 0.25 m grid), ``sim.camera_pitch_deg`` (their horizon), ``sim.min_box_area`` 1
  (every box of the release is kept), ``collect.depth`` =
  ``max_steps``, the task counts, ``collect.min_objects`` (the fewest objects of a start
  frame); ``cache``, ``pretrain``, ``train`` and ``evaluate`` run on it with ``-c
  STORE/config.yaml``.
- the pretraining split (the release has none: the authors pretrained on LVIS + their own
  frames) holds the training tasks' start frames (``roots``), every state of their trees
  (``states``) or nothing (``none``: for a detector imported with its weights).

Everything is written to a hidden sibling folder and renamed to ``--out`` when complete, so a
failed import leaves nothing behind; importing the same release twice gives the same bytes.
"""

from __future__ import annotations

import json
import math
import os
import re
import shutil
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import yaml
from PIL import Image
from tqdm import tqdm

from interactron import atomic
from interactron.config import Config, with_values
from interactron.data.store import (
    FORMAT_VERSION,
    StoreError,
    atomic_write_json,
    coco_dict,
    code_version,
    frames_file_bytes,
    store_identity,
    unit_path,
)
from interactron.integrity import sha256, sha256_bytes
from interactron.sim.base import ACTION_NAMES, Observation
from interactron.sim.thor import instance_id_of, pose_from_thor

SPLITS = ("train", "test")
ANNOTATIONS = {split: Path("annotations") / f"interactron_v1_{split}.json" for split in SPLITS}
RELEASE_ACTIONS = ACTION_NAMES  # their metadata.actions, in the order our actions take
RELEASE_VOCABULARY = 1235  # LVIS + iTHOR categories (paper, appendix)
RELEASE_MOVE_STEP = 0.25  # metres: their collection's grid size
PRETRAIN_CHOICES = ("roots", "states", "none")
CONFIG_FILE = "config.yaml"
SCENE_NAME = re.compile(r"FloorPlan(\d+)_(\d+)")
STATE_NAME = re.compile(r"pos=\[(-?[\d.]+),(-?[\d.]+),(-?[\d.]+)\]_rot=\[(-?\d+)deg\]")
BOX_FIX = "fix it to x, y, w, h with 0 <= x, 0 <= y, x + w <= width, y + h <= height, or drop it"
LAYOUT_FIX = ("point import-release at the folder the release's data.tar.gz unpacks to "
              "(annotations/, train/, test/)")


class ReleaseError(StoreError):
    """A release that cannot be imported; the message names what and the fix."""


@dataclass
class ReleaseTask:
    """One task of the release: its tree (breadth first from the root) and its states."""

    split: str
    index: int
    scene_name: str
    root: str
    names: list[str]  # state k's name
    states: list[dict[str, Any]]
    transitions: np.ndarray  # (S, 4) int32, -1 below full depth
    success: np.ndarray  # (S, 4) bool
    depth: np.ndarray  # (S,) int8

    @property
    def where(self) -> str:
        return f"{ANNOTATIONS[self.split]} task {self.index} ({self.scene_name})"

    @property
    def scene(self) -> int:
        return int(SCENE_NAME.fullmatch(self.scene_name).group(1))  # type: ignore[union-attr]

    @property
    def episode(self) -> int:
        return int(SCENE_NAME.fullmatch(self.scene_name).group(2))  # type: ignore[union-attr]


# -- reading the annotations ----------------------------------------------------------------
def read_annotations(src: Path, split: str) -> dict[str, Any]:
    """One split's annotation file, checked to hold a ``data`` list and a ``metadata`` dict."""
    path = src / ANNOTATIONS[split]
    if not path.is_file():
        raise ReleaseError(f"{src} lacks {ANNOTATIONS[split]}; {LAYOUT_FIX}")
    try:
        ann = json.loads(path.read_bytes().decode("utf-8"))
    except (UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise ReleaseError(f"{path} is not JSON ({str(exc).splitlines()[0]}); unpack the "
                           "release's data.tar.gz again") from None
    if not isinstance(ann, dict) or not isinstance(ann.get("data"), list) or not isinstance(
            ann.get("metadata"), dict):
        raise ReleaseError(f"{path} holds no 'data' list of tasks and 'metadata'; unpack the "
                           "release's data.tar.gz again")
    return ann


def tree_settings(metadata: dict[str, dict[str, Any]]) -> tuple[int, float]:
    """``max_steps`` and ``rotation_angle`` of the release, the same in both splits, whose
    actions must be the four the store knows."""
    values = []
    for split, meta in metadata.items():
        where = ANNOTATIONS[split]
        if list(meta.get("actions", [])) != list(RELEASE_ACTIONS):
            raise ReleaseError(f"{where} lists actions {meta.get('actions')}; the store takes "
                               f"{', '.join(RELEASE_ACTIONS)} (in that order): import a release "
                               "of those")
        steps, angle = meta.get("max_steps"), meta.get("rotation_angle")
        if not _is_int(steps) or steps < 1 or not _is_number(angle):
            raise ReleaseError(f"{where}: metadata needs an integer max_steps >= 1 and a "
                               "rotation_angle; unpack the release's data.tar.gz again")
        values.append((int(steps), float(angle)))
    if len(set(values)) > 1:
        raise ReleaseError(f"the splits differ in (max_steps, rotation_angle): {values}; "
                           "import the train and test annotations of one release")
    return values[0]


def _is_int(value: Any) -> bool:
    return isinstance(value, int) and not isinstance(value, bool)


def _is_number(value: Any) -> bool:
    return (isinstance(value, int | float) and not isinstance(value, bool)
            and math.isfinite(value))


def read_task(raw: Any, split: str, index: int, max_steps: int) -> ReleaseTask:
    """A task's tree: its states reachable within ``max_steps`` actions, breadth first."""
    where = f"{ANNOTATIONS[split]} task {index}"
    if not isinstance(raw, dict) or not isinstance(raw.get("state_table"), dict):
        raise ReleaseError(f"{where} has no state_table; unpack the release again or drop "
                           "the task")
    scene_name = raw.get("scene_name")
    if not isinstance(scene_name, str) or not SCENE_NAME.fullmatch(scene_name):
        raise ReleaseError(f"{where} has scene_name {scene_name!r}, not FloorPlanN_IIIII; "
                           "give it the scene and index its images' folder is named by")
    where = f"{where} ({scene_name})"
    table, root = raw["state_table"], raw.get("root")
    if not isinstance(root, str) or root not in table:
        raise ReleaseError(f"{where} has no root (the name of its start state in its "
                           f"state_table; found {root!r}); add it or drop the task")
    names, index_of, depths = [root], {root: 0}, [0]
    rows: dict[int, list[int]] = {}
    frontier = [0]
    for level in range(max_steps):
        reached = []
        for s in frontier:
            row = []
            for action in RELEASE_ACTIONS:
                target = _next_state(table, names[s], action, level, where)
                if target not in index_of:
                    index_of[target] = len(names)
                    names.append(target)
                    depths.append(level + 1)
                    reached.append(index_of[target])
                row.append(index_of[target])
            rows[s] = row
        frontier = reached
    odd = next((n for n in names if not isinstance(table[n], dict)), None)
    if odd is not None:
        raise ReleaseError(f"{where}: state {odd} is no JSON object; unpack the release again "
                           "or drop the task")
    transitions = np.full((len(names), len(RELEASE_ACTIONS)), -1, np.int32)
    for s, row in rows.items():
        transitions[s] = row
    success = (transitions >= 0) & (transitions != np.arange(len(names))[:, None])
    return ReleaseTask(split, index, scene_name, root, names, [table[n] for n in names],
                       transitions, success, np.array(depths, np.int8))


def _next_state(table: dict[str, Any], name: str, action: str, level: int, where: str) -> str:
    """The state ``action`` leads to from state ``name`` (at depth ``level``), checked."""
    state = table[name]
    actions = state.get("actions") if isinstance(state, dict) else None
    if not isinstance(actions, dict) or action not in actions:
        raise ReleaseError(f"{where}: state {name} at depth {level} has no action {action}, "
                           "but the tree reaches max_steps below it; add it or drop the task")
    target = actions[action]
    if not isinstance(target, str) or target not in table:
        raise ReleaseError(f"{where}: action {action} of state {name} leads to {target!r}, "
                           "which is not in its state_table; add that state or drop the task")
    return target


# -- the vocabulary -------------------------------------------------------------------------
def read_vocabulary(path: Path | None) -> list[str]:
    """Category names by ``category_id``: a JSON list of distinct names, else generic ones."""
    if path is None:
        return [f"category_{i:04d}" for i in range(RELEASE_VOCABULARY)]
    fix = "give a JSON list of distinct names, the name of category_id k at index k"
    try:
        names = json.loads(Path(path).read_bytes().decode("utf-8"))
    except OSError as exc:
        raise ReleaseError(f"--vocabulary {path}: {exc.strerror or exc}; {fix}") from None
    except (UnicodeDecodeError, json.JSONDecodeError):
        raise ReleaseError(f"--vocabulary {path} is not JSON; {fix}") from None
    if (not isinstance(names, list) or not names or not all(
            isinstance(n, str) and n for n in names) or len(set(names)) != len(names)):
        raise ReleaseError(f"--vocabulary {path} is no list of distinct names; {fix}")
    return names


# -- frames ---------------------------------------------------------------------------------
def read_image(path: Path, size: int, where: str) -> tuple[np.ndarray, tuple[int, int]]:
    """A state's frame as (size, size, 3) uint8 (resized where it is of another size), and
    the width and height it had."""
    if not path.is_file():
        raise ReleaseError(f"{where} lacks its image {path}; unpack the release's train/ and "
                           "test/ image folders beside annotations/")
    try:
        with Image.open(path) as im:
            rgb = im.convert("RGB")
    except (OSError, SyntaxError, ValueError) as exc:
        raise ReleaseError(f"{path} is no readable image ({str(exc).splitlines()[0]}); "
                           "unpack the release again") from None
    shape = rgb.size
    if shape != (size, size):
        rgb = rgb.resize((size, size), Image.Resampling.BILINEAR)
    return np.asarray(rgb), shape


def read_truth(state: dict[str, Any], image: tuple[int, int], categories: int, where: str
               ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """A state's objects, by object id: x, y, w, h boxes, category ids and instance ids;
    a box outside the image or an unknown category is refused."""
    detections = state.get("detections")
    if not isinstance(detections, dict):
        raise ReleaseError(f"{where} has no detections; add them ({{}} for none) or drop "
                           "the task")
    boxes, cats, ids = [], [], []
    for oid in sorted(detections):
        det = detections[oid]
        box = det.get("bbox") if isinstance(det, dict) else None
        if not _inside(box, image):
            raise ReleaseError(f"{where}, object {oid}: bbox {box} lies outside the "
                               f"{image[0]}x{image[1]} image; {BOX_FIX}")
        cat = det.get("category_id")
        if not _is_int(cat) or not 0 <= cat < categories:
            raise ReleaseError(f"{where}, object {oid}: category_id {cat!r} is not in the "
                               f"{categories}-name vocabulary; pass --vocabulary with the "
                               "release's names (a JSON list, index = category_id)")
        boxes.append([float(v) for v in box])  # type: ignore[union-attr]
        cats.append(cat)
        ids.append(instance_id_of(oid))
    return (np.array(boxes, np.float64).reshape(-1, 4), np.array(cats, np.int64),
            np.array(ids, np.int64))


def _inside(box: Any, image: tuple[int, int]) -> bool:
    """Whether ``box`` is four numbers x, y, w, h of a box within a width x height image."""
    if not isinstance(box, list) or len(box) != 4 or not all(_is_number(v) for v in box):
        return False
    x, y, w, h = box
    return min(x, y, w, h) >= 0 and x + w <= image[0] and y + h <= image[1]


def observation(task: ReleaseTask, s: int, src: Path, size: int, categories: int
                ) -> tuple[Observation, tuple[int, int]]:
    """State ``s`` of ``task`` as a store frame (boxes scaled to ``size``), and the size of
    the release's image."""
    name = task.names[s]
    where = f"{task.where}, state {name}"
    rgb, shape = read_image(src / task.split / task.scene_name / f"{name}.jpg", size, where)
    xywh, cats, ids = read_truth(task.states[s], shape, categories, where)
    scale = np.array([size / shape[0], size / shape[1]] * 2)
    xyxy = np.concatenate([xywh[:, :2], xywh[:, :2] + xywh[:, 2:]], axis=1) * scale
    areas = np.rint((xyxy[:, 2] - xyxy[:, 0]) * (xyxy[:, 3] - xyxy[:, 1])).astype(np.int64)
    return Observation(rgb, xyxy.astype(np.float32), cats, ids, areas), shape


def state_pose(name: str, state: dict[str, Any], where: str) -> np.ndarray:
    """A state's floor pose (x, y, yaw) from its ``pos`` and ``rot`` (else from its name)."""
    pos, rot = state.get("pos"), state.get("rot")
    if isinstance(pos, dict) and isinstance(rot, dict) and all(
            _is_number(v) for v in (pos.get("x"), pos.get("z"), rot.get("y"))):
        return pose_from_thor(pos, rot["y"]).as_array()
    match = STATE_NAME.fullmatch(name)
    if match is None:
        raise ReleaseError(f"{where}: state {name} has no pos and rot and is not named "
                           "pos=[x,y,z]_rot=[Ndeg]; add its pose")
    x, _, z, yaw = (float(v) for v in match.groups())
    return pose_from_thor({"x": x, "z": z}, yaw).as_array()


# -- writing --------------------------------------------------------------------------------
@dataclass
class Written:
    """What the import has written so far: each file's SHA-256, COCO images and truth."""

    checksums: dict[str, str] = field(default_factory=dict)
    coco: dict[str, tuple[list[dict[str, Any]], list[tuple[np.ndarray, ...]]]] = field(
        default_factory=lambda: {name: ([], []) for name in ("pretrain", "train_frame0",
                                                             "test_frame0")})
    frames: dict[str, int] = field(default_factory=lambda: dict.fromkeys(SPLITS, 0))
    shards: list[int] = field(default_factory=list)
    image_sizes: set[tuple[int, int]] = field(default_factory=set)

    def write(self, root: Path, rel: str, data: bytes) -> None:
        atomic.write_bytes(root / rel, data)
        self.checksums[rel] = sha256_bytes(data)

    def add_image(self, name: str, rel: str, row: int, obs: Observation, size: int) -> None:
        """An image of COCO file ``name``: row ``row`` of unit file ``rel``."""
        images, truths = self.coco[name]
        images.append({"id": len(images) + 1, "width": size, "height": size,
                       "file_name": f"{rel}#{row}"})
        truths.append((obs.boxes, obs.categories, obs.instance_ids, obs.areas))


class PretrainShards:
    """Pretraining frames, written in shards of at most ``limit`` frames of one scene."""

    def __init__(self, root: Path, cfg: Config, written: Written, every_state: bool) -> None:
        self.root, self.cfg, self.written = root, cfg, written
        self.limit, self.every_state = cfg.collect.pretrain_shard_frames, every_state
        self.frames: list[Observation] = []
        self.rows: list[tuple[np.ndarray, int, int, int]] = []  # pose, episode, task, state
        self.scene, self.first = -1, 0

    def add(self, obs: Observation, task: ReleaseTask, s: int, pose: np.ndarray) -> None:
        if self.frames and (task.scene != self.scene or len(self.frames) == self.limit):
            self.flush()
        self.scene = task.scene
        self.frames.append(obs)
        self.rows.append((pose, task.episode, task.index, s))

    def flush(self) -> None:
        if not self.frames:
            return
        index = len(self.written.shards)
        rel = str(unit_path(self.root, "pretrain", index).relative_to(self.root))
        arrays = {"poses": np.array([r[0] for r in self.rows]).reshape(-1, 3),
                  "episodes": np.array([r[1] for r in self.rows], np.int64),
                  "release_tasks": np.array([r[2] for r in self.rows], np.int64),
                  "release_states": np.array([r[3] for r in self.rows], np.int64)}
        meta = {"split": "pretrain", "index": index, "scene": self.scene,
                "first_frame": self.first}
        c = self.cfg.collect
        self.written.write(self.root, rel, frames_file_bytes(self.frames, meta, arrays,
                                                             c.image_format, c.image_quality))
        for row, obs in enumerate(self.frames):
            self.written.add_image("pretrain", rel, row, obs, self.cfg.sim.image_size)
        self.written.shards.append(len(self.frames))
        self.first += len(self.frames)
        self.frames, self.rows = [], []


def write_task(task: ReleaseTask, src: Path, root: Path, cfg: Config, categories: int,
               written: Written, pretrain: PretrainShards | None) -> None:
    """A task's file (every state's frame, the tree and the poses), written atomically."""
    size = cfg.sim.image_size
    frames, poses = [], []
    for s in range(len(task.names)):
        obs, shape = observation(task, s, src, size, categories)
        written.image_sizes.add(shape)
        frames.append(obs)
        poses.append(state_pose(task.names[s], task.states[s], task.where))
        if pretrain is not None and (s == 0 or pretrain.every_state):
            pretrain.add(obs, task, s, poses[-1])
    arrays = {"poses": np.array(poses).reshape(-1, 3), "transitions": task.transitions,
              "success": task.success, "depth": task.depth,
              "state_names": np.array([n.encode() for n in task.names])}
    meta = {"split": task.split, "index": task.index, "scene": task.scene,
            "episode": task.episode, "depth_limit": int(cfg.collect.depth),
            "scene_name": task.scene_name, "root": task.root}
    rel = str(unit_path(root, task.split, task.index).relative_to(root))
    c = cfg.collect
    written.write(root, rel, frames_file_bytes(frames, meta, arrays, c.image_format,
                                               c.image_quality))
    written.add_image(f"{task.split}_frame0", rel, 0, frames[0], size)
    written.frames[task.split] += len(frames)


def release_config(cfg: Config, out: Path, tasks: dict[str, list[ReleaseTask]],
                   steps: int, angle: float, pretrain_frames: int) -> Config:
    """``cfg`` with what the release decides (see the module docstring)."""
    roots = [t.states[0] for split in SPLITS for t in tasks[split]]
    horizons = {float(r.get("hor", 0.0)) for r in roots if _is_number(r.get("hor", 0.0))}
    objects = [len(r.get("detections") or {}) for r in roots]
    sim: dict[str, Any] = {"backend": "thor", "rotate_step_deg": float(angle),
                           "move_step": RELEASE_MOVE_STEP, "min_box_area": 1}  # all kept
    if len(horizons) == 1:  # THOR's horizon looks down when positive, our pitch when negative
        sim["camera_pitch_deg"] = 0.0 - horizons.pop()  # (0.0 - 0.0: no -0.0)
    collect = {"depth": steps, "n_train_tasks": len(tasks["train"]),
               "n_test_tasks": len(tasks["test"]), "n_pretrain_frames": pretrain_frames,
               "min_objects": min(objects, default=0)}
    return with_values(cfg, {"store": str(out), "sim": sim, "collect": collect},
                       "import-release")


def write_coco(root: Path, written: Written, names: list[str], evaluated: list[int]
               ) -> dict[str, str]:
    """The COCO ground truth of each split's scored frames, listing the evaluated
    categories alone; returns each file's SHA-256."""
    keep = {c + 1 for c in evaluated}
    out = {}
    for name, (images, truths) in written.coco.items():
        coco = coco_dict(names, images, truths)
        coco["categories"] = [c for c in coco["categories"] if c["id"] in keep]
        data = json.dumps(coco, indent=1, sort_keys=True).encode()
        atomic.write_bytes(root / "coco" / f"{name}.json", data)
        out[f"coco/{name}.json"] = sha256_bytes(data)
    return out


def evaluated_categories(tasks: dict[str, list[ReleaseTask]]) -> list[int]:
    """The category ids that occur in the release's annotations (of the states imported)."""
    found = {det["category_id"] for split in SPLITS for t in tasks[split] for state in t.states
             for det in state["detections"].values()}
    return sorted(found)


def manifest_of(cfg: Config, written: Written, names: list[str], coco: dict[str, str],
                release: dict[str, Any], root: Path) -> dict[str, Any]:
    """The store's manifest, as :func:`interactron.data.collect.finalize` writes one."""
    counts: dict[str, int] = {"pretrain_frames": sum(written.shards)}
    for split in SPLITS:
        counts[f"{split}_frames"] = written.frames[split]
        counts[f"{split}_tasks"] = len(written.coco[f"{split}_frame0"][0])
    for name, (_, truths) in written.coco.items():
        counts[f"{name}_objects"] = int(sum(len(t[0]) for t in truths))
    return {"format_version": FORMAT_VERSION, "identity": store_identity(cfg.to_dict()),
            "code_version": code_version(), "categories": names, "counts": counts,
            "pretrain_shards": written.shards, "checksums": dict(sorted(
                written.checksums.items())), "coco_checksums": coco,
            "bytes": int(sum((root / p).stat().st_size for p in written.checksums)),
            "release": release}


def check_out(out: Path) -> None:
    """Refuse an ``--out`` that exists and is not an empty folder (never written over)."""
    if out.exists() and (not out.is_dir() or any(out.iterdir())):
        raise ReleaseError(f"--out {out} already exists and is not an empty folder; delete it "
                           "or choose another --out")


def _partial(out: Path) -> Path:
    """The hidden sibling an import into ``out`` writes (this process's)."""
    return out.parent / f".{out.name}.import-{os.getpid()}.tmp"


def _remove_stale(out: Path) -> None:
    """Remove what imports into ``out`` that were killed left behind (their process gone)."""
    for tmp in out.parent.glob(f".{out.name}.import-*.tmp"):
        pid = tmp.name.rsplit("-", 1)[-1].removesuffix(".tmp")
        if pid.isdigit() and int(pid) != os.getpid() and not _alive(int(pid)):
            shutil.rmtree(tmp, ignore_errors=True)


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


def import_release(src: Path, out: Path, cfg: Config, vocabulary: Path | None = None,
                   pretrain: str = "roots", progress: bool = True) -> dict[str, Any]:
    """Import the release unpacked at ``src`` into a new store ``out``, written as ``cfg``
    says (image size and format, pretraining shard size); returns the manifest."""
    src, out = Path(src), Path(out)
    if pretrain not in PRETRAIN_CHOICES:
        raise ReleaseError(f"--pretrain-frames is {pretrain!r}; choose one of "
                           f"{', '.join(PRETRAIN_CHOICES)}")
    check_out(out)
    names = read_vocabulary(vocabulary)
    raw = {split: read_annotations(src, split) for split in SPLITS}
    steps, angle = tree_settings({split: raw[split]["metadata"] for split in SPLITS})
    tasks = {split: [read_task(t, split, i, steps) for i, t in enumerate(raw[split]["data"])]
             for split in SPLITS}
    n_pretrain = {"roots": len(tasks["train"]), "none": 0,
                  "states": sum(len(t.names) for t in tasks["train"])}[pretrain]
    store_cfg = release_config(cfg, out, tasks, steps, angle, n_pretrain)
    release = {"annotations": {s: sha256(src / ANNOTATIONS[s]) for s in SPLITS},
               "vocabulary": "generic" if vocabulary is None else "given",
               "pretrain_frames": pretrain, "max_steps": steps}
    out.parent.mkdir(parents=True, exist_ok=True)
    _remove_stale(out)
    tmp = _partial(out)
    try:
        tmp.mkdir()
        manifest = _write(src, tmp, store_cfg, tasks, names, release, progress, out.name)
        atomic_write_json(tmp / "manifest.json", manifest)  # last: the store is complete
        if out.exists():
            out.rmdir()  # empty (checked): the rename takes its place
        tmp.rename(out)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    return manifest


def _write(src: Path, root: Path, cfg: Config, tasks: dict[str, list[ReleaseTask]],
           names: list[str], release: dict[str, Any], progress: bool, label: str
           ) -> dict[str, Any]:
    """Every unit file, the config and the COCO files of the store into ``root``; returns
    the manifest to write last."""
    written = Written()
    mode = release["pretrain_frames"]
    shards = None if mode == "none" else PretrainShards(root, cfg, written, mode == "states")
    everything = [t for split in SPLITS for t in tasks[split]]
    for task in tqdm(everything, desc=f"import {label}", unit="task", disable=not progress,
                     dynamic_ncols=True):
        write_task(task, src, root, cfg, len(names), written,
                   shards if task.split == "train" else None)
    if shards is not None:
        shards.flush()
    text = ("# the config of this store, written by `interactron import-release`: pass it as "
            "-c to pretrain, cache, train and evaluate\n"
            + yaml.safe_dump(cfg.to_dict(), sort_keys=False))
    written.write(root, CONFIG_FILE, text.encode())
    evaluated = evaluated_categories(tasks)
    coco = write_coco(root, written, names, evaluated)
    sizes = sorted(written.image_sizes)
    release = {**release, "evaluated_categories": evaluated,
               "source_image_sizes": [list(s) for s in sizes],
               "resized": any(s != (cfg.sim.image_size,) * 2 for s in sizes)}
    return manifest_of(cfg, written, names, coco, release, root)
