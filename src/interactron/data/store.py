"""The on-disk store: one HDF5 file per task (its whole action tree) or pretraining shard.

Layout of a store directory::

    progress.json              written when a collection starts (its config)
    units.sha256               each unit file's SHA-256 as written (for resuming, repairing)
    .lock                      held by the one process that writes the store
    pretrain/shard_00000.h5    pretraining frames
    train/task_00000.h5        a task: every distinct state of its action tree
    test/task_00000.h5
    coco/{pretrain,train_frame0,test_frame0}.json   COCO ground truth
    manifest.json              written last: config, code version, counts, every file's
                               SHA-256; sealed (its own SHA-256 inside)

The manifest's identity holds every current setting of the ``sim`` and ``collect`` sections; a
manifest that lacks one (a store collected before it was added) is of an older layout, which
``interactron migrate`` upgrades. Keys and the store's digest are computed from its keyed form
(:func:`keyed_identity`: the added settings left out at the value every earlier store had), so
the upgrade moves none.

Every file is written to a temporary name and renamed, so a killed collection never leaves a
file that reads as complete; a store without ``manifest.json`` is incomplete. The manifest is
sealed (:mod:`interactron.integrity`) and lists the SHA-256 of every unit and COCO file, which
is checked when the file is first opened, so a damaged file is named, never read as data.
Images are stored encoded (JPEG by default) in variable-length byte datasets, so reading one
state decodes one image; files are opened lazily per process, so DataLoader workers can read
at random.
"""

from __future__ import annotations

import dataclasses
import hashlib
import io
import os
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import h5py
import numpy as np
from PIL import Image

from interactron import __version__, atomic
from interactron.config import CollectConfig, SimConfig, added_at, build, first_difference
from interactron.data.tree import follow
from interactron.integrity import (
    DamagedFile,
    older_layout,
    read_json,
    sealed_json,
    sha256,
    sha256_bytes,
)
from interactron.sim import scene_ids
from interactron.sim.base import Observation

FORMAT_VERSION = 1
SPLITS = ("pretrain", "train", "test")


class StoreError(RuntimeError):
    """A store that is missing, incomplete, damaged, of another version or of another config."""


REPAIR = ("rerun the `interactron collect` that made the store (its config and --out): it "
          "renders damaged and missing unit files again")
MANIFEST_FIX = ("delete manifest.json and rerun the `interactron collect` that made the store "
                "(its config and --out): it checks every unit file and writes the manifest again")


def encode_image(rgb: np.ndarray, fmt: str, quality: int) -> np.ndarray:
    """Encode an (H, W, 3) uint8 image to bytes (as a uint8 array) in ``fmt``."""
    buf = io.BytesIO()
    kwargs: dict[str, Any] = {"quality": quality} if fmt in ("jpeg", "webp") else {}
    if fmt == "webp" and quality >= 100:
        kwargs = {"lossless": True}
    Image.fromarray(rgb).save(buf, format=fmt.upper(), **kwargs)
    return np.frombuffer(buf.getvalue(), np.uint8)


def decode_image(data: np.ndarray) -> np.ndarray:
    """Decode bytes written by :func:`encode_image` back to (H, W, 3) uint8."""
    with Image.open(io.BytesIO(data.tobytes())) as im:
        return np.asarray(im.convert("RGB"))


def atomic_write_json(path: Path, obj: Any) -> None:
    """Write ``obj`` as sealed JSON (its own SHA-256 inside), atomically."""
    atomic.write_bytes(path, sealed_json(obj))


def frames_file_bytes(observations: list[Observation], meta: dict[str, Any],
                      arrays: dict[str, np.ndarray], fmt: str, quality: int) -> bytes:
    """Frames + ground truth (+ extra ``arrays``) as the bytes of an HDF5 file, made in memory
    (the bytes the file would have on disk), so that writing it can fail only in Python."""
    counts = [o.num_objects for o in observations]
    offsets = np.concatenate([[0], np.cumsum(counts)]).astype(np.int64)
    cat = lambda name, shape, dt: (  # noqa: E731
        np.concatenate([getattr(o, name) for o in observations]).astype(dt)
        if offsets[-1] else np.zeros(shape, dt))
    with h5py.File(f"unit-{os.getpid()}.h5", "w", driver="core", backing_store=False) as h5:
        images = h5.create_dataset("images", (len(observations),),
                                   dtype=h5py.vlen_dtype(np.uint8))
        for i, o in enumerate(observations):
            images[i] = encode_image(o.rgb, fmt, quality)
        h5["box_offsets"] = offsets
        h5["boxes"] = cat("boxes", (0, 4), np.float32)
        h5["categories"] = cat("categories", (0,), np.int64)
        h5["instance_ids"] = cat("instance_ids", (0,), np.int64)
        h5["areas"] = cat("areas", (0,), np.int64)
        for key, value in arrays.items():
            h5[key] = value
        for key, value in meta.items():
            h5.attrs[key] = value
        h5.attrs["image_size"] = observations[0].rgb.shape[0] if observations else 0
        h5.flush()
        return h5.id.get_file_image()


def write_frames_file(path: Path, observations: list[Observation], meta: dict[str, Any],
                      arrays: dict[str, np.ndarray], fmt: str, quality: int) -> str:
    """Write frames + ground truth (+ extra ``arrays``) to an HDF5 file, atomically; returns
    the file's SHA-256."""
    data = frames_file_bytes(observations, meta, arrays, fmt, quality)
    atomic.write_bytes(path, data)
    return hashlib.sha256(data).hexdigest()


@dataclass
class Frame:
    """One stored frame with its ground truth."""

    rgb: np.ndarray
    boxes: np.ndarray  # (N, 4) x0, y0, x1, y1 pixels
    categories: np.ndarray
    instance_ids: np.ndarray
    areas: np.ndarray


class FramesFile:
    """Lazy reader of one HDF5 file written by :func:`write_frames_file`."""

    def __init__(self, path: Path) -> None:
        self.path = path
        self._h5: h5py.File | None = None
        self._pid = -1

    def damaged(self, exc: BaseException) -> StoreError:
        """The one-line error for this file, whatever reading it raised."""
        text = (str(exc).strip().splitlines() or [type(exc).__name__])[0]
        return StoreError(f"{self.path} is damaged ({text}); {REPAIR}")

    @property
    def h5(self) -> h5py.File:
        if self._h5 is None or self._pid != os.getpid():  # reopen after a fork
            try:
                self._h5 = h5py.File(self.path, "r")
            except OSError as exc:
                raise self.damaged(exc) from None
            self._pid = os.getpid()
        return self._h5

    def _read(self, fn: Any) -> Any:
        """``fn(h5)``, a damaged file's error (missing dataset, bad data) said in one line."""
        try:
            return fn(self.h5)
        except StoreError:
            raise
        except (KeyError, OSError, ValueError, TypeError, IndexError) as exc:
            raise self.damaged(exc) from None

    def __len__(self) -> int:
        return self._read(lambda h5: len(h5["images"]))

    @property
    def attrs(self) -> dict[str, Any]:
        return self._read(lambda h5: dict(h5.attrs))

    def array(self, name: str) -> np.ndarray:
        return self._read(lambda h5: h5[name][()])

    def frame(self, i: int) -> Frame:
        try:
            return Frame(decode_image(self._read(lambda h5: h5["images"][i])), *self.truth(i))
        except (OSError, ValueError, SyntaxError) as exc:  # an image that does not decode
            raise self.damaged(exc) from None

    def truth(self, i: int) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Ground truth of frame ``i`` without decoding its image: boxes, cats, ids, areas."""
        def read(h5: h5py.File) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
            lo, hi = h5["box_offsets"][i : i + 2]
            return (h5["boxes"][lo:hi], h5["categories"][lo:hi], h5["instance_ids"][lo:hi],
                    h5["areas"][lo:hi])
        return self._read(read)

    def close(self) -> None:
        if self._h5 is not None:
            self._h5.close()
            self._h5 = None


def unit_path(root: Path, split: str, index: int) -> Path:
    """Where pretraining shard / task ``index`` of ``split`` lives."""
    name = "shard" if split == "pretrain" else "task"
    return root / split / f"{name}_{index:05d}.h5"


PRETRAIN_ONLY = ("collect.n_pretrain_frames", "collect.pretrain_shard_frames")  # not tasks
# a config's seed is also its run's: the seeds of a study all train and are scored on the one
# store their preset collected (its own seed is in its manifest), so runs do not compare it
RUN_SEED = ("seed",)
HOW_NOT_WHAT = ("workers", "max_retries")  # collect settings that do not change the content
# what decides the test tasks (their scenes, start poses, trees and truth) besides the seed: the
# other settings change only how they look (sim.domain: the transfer domain shows the same
# tasks) or the other splits
NOT_TEST_TASKS = {"sim": ("domain", "shadows", "thor_executable"),
                  "collect": ("n_pretrain_frames", "n_train_tasks", "pretrain_shard_frames",
                              "image_format", "image_quality")}


# world and collection settings added after stores were first collected (their metadata's
# ``added_at``): at those values they change nothing, and the keyed form of an identity leaves
# them out, so the stores collected before them keep their keys
SIM_ADDED = {name.split(".", 1)[1]: value for name, value in added_at().items()
             if name.startswith("sim.")}
COLLECT_ADDED = {name.split(".", 1)[1]: value for name, value in added_at().items()
                 if name.startswith("collect.")}
ADDED_IN = {"sim": SIM_ADDED, "collect": COLLECT_ADDED}
_ABSENT = object()  # a setting no addition names
# what a current manifest's identity holds in each section
CURRENT = {"sim": tuple(f.name for f in dataclasses.fields(SimConfig)),
           "collect": tuple(f.name for f in dataclasses.fields(CollectConfig)
                            if f.name not in HOW_NOT_WHAT)}


def store_identity(cfg_dict: dict[str, Any]) -> dict[str, Any]:
    """The part of a config that determines a store's content: every current setting of its
    ``sim`` and ``collect`` sections (what a manifest holds)."""
    return {"seed": cfg_dict["seed"], "sim": dict(cfg_dict["sim"]),
            "collect": {k: v for k, v in cfg_dict["collect"].items() if k not in HOW_NOT_WHAT}}


def keyed_identity(identity: dict[str, Any]) -> dict[str, Any]:
    """A store identity without the settings added since stores were first keyed, where they
    are at the value every earlier store had: the form every key and digest is computed
    from, so that neither adding a setting nor migrating a manifest moves one."""
    return {**identity, **{section: {k: v for k, v in identity[section].items()
                                     if added.get(k, _ABSENT) != v}
                           for section, added in ADDED_IN.items()}}


def manifest_digest(manifest: dict[str, Any]) -> str:
    """SHA-256 of a manifest (its parsed object) as sealed with its identity keyed: the bytes
    the manifest had when written in the keyed form (every store's until manifests held every
    setting), so an upgraded manifest keeps its store's digest."""
    return sha256_bytes(sealed_json({**manifest,
                                     "identity": keyed_identity(manifest["identity"])}))


COMPATIBLE = {  # what a store of other scenes must share with a checkpoint's own store
    "sim": ("backend", "image_size", "fov_deg", "camera_height", "camera_pitch_deg",
            "move_step", "rotate_step_deg", "min_box_area", "domain", "world_seed", "world",
            "twin_pairs", "extra_categories", "detail_pairs"),
    "collect": ("depth", "min_objects"),
}


def test_task_identity(identity: dict[str, Any]) -> dict[str, Any]:
    """The part of a store identity (:func:`store_identity`) that decides its test tasks."""
    return {section: ({k: v for k, v in value.items() if k not in NOT_TEST_TASKS[section]}
                      if section in NOT_TEST_TASKS else value)
            for section, value in identity.items()}


OTHER_KINDS = ("meta.json", "model.safetensors", "state.pt")  # a run, checkpoint or cache


def _no_store(root: Path) -> str:
    """Why ``root`` (no manifest, no shard, no collection begun) opens no store, and the fix:
    a folder of another kind is said to be one (collect would refuse it as --out)."""
    held = [name for name in OTHER_KINDS if (root / name).is_file()]
    if held:
        return (f"{root} is no store: it holds {', '.join(held)} (a run, a checkpoint or a "
                "feature cache); pass the folder of a store (`interactron collect --out "
                "NEW_FOLDER` makes one)")
    return f"no store at {root}; create one with `interactron collect --out {root}`"


class Store:
    """Read access to a complete store; raises :class:`StoreError` with the fix otherwise."""

    def __init__(self, root: str | Path, expect: dict[str, Any] | None = None,
                 ignore: tuple[str, ...] = ()) -> None:
        """Open the store at ``root``; ``expect``: a config (as a dict) it must have been
        collected with, except for the dotted keys of ``ignore``."""
        self.root = Path(root)
        manifest = self.root / "manifest.json"
        if not manifest.is_file():
            if (self.root / "shard.json").is_file():
                raise StoreError(f"{self.root} is one shard of a collection; merge all of its "
                                 "shards with `interactron merge-stores OUT SHARD_DIR...`")
            if (self.root / "progress.json").is_file():
                raise StoreError(f"store {self.root} is incomplete (its collection was "
                                 "interrupted); rerun the same `interactron collect` to finish it")
            raise StoreError(_no_store(self.root))
        self.manifest = read_manifest(manifest)
        if expect is not None:
            diff = first_difference(self.manifest["identity"], store_identity(expect),
                                    ignore=ignore)
            if diff:
                raise StoreError(f"store {self.root} was collected with another config: {diff}; "
                                 "collect a new store or point to the matching one")
        self.categories: list[str] = self.manifest["categories"]
        self.counts: dict[str, int] = self.manifest["counts"]
        self.image_size: int = self.manifest["identity"]["sim"]["image_size"]
        self._files: dict[tuple[str, int], FramesFile] = {}
        self._checked: set[str] = set()  # files whose checksum this process has verified

    def verify(self, rel: str) -> Path:
        """``root/rel``, its SHA-256 checked against the manifest (once per process); a
        missing or damaged file raises the :class:`StoreError` that says how to repair it."""
        path = self.root / rel
        if rel in self._checked:
            return path
        listed = {**self.manifest["checksums"], **self.manifest["coco_checksums"]}
        if not path.is_file():
            raise StoreError(f"store {self.root} lacks {rel}; it is damaged: {REPAIR}")
        if rel not in listed:
            raise StoreError(f"{self.root / 'manifest.json'} does not list {rel}; it is damaged:"
                             f" {MANIFEST_FIX}")
        if sha256(path) != listed[rel]:
            raise StoreError(f"{path} is damaged (its SHA-256 differs from the manifest's); "
                             f"{REPAIR}")
        self._checked.add(rel)
        return path

    @property
    def digest(self) -> str:
        """SHA-256 of the manifest (which lists every file's) in its keyed form
        (:func:`manifest_digest`): the identity of the content."""
        return manifest_digest(self.manifest)

    def check_test_tasks(self, cfg_dict: dict[str, Any], whose: str) -> None:
        """Refuse a store whose test tasks are not the ones ``cfg_dict`` (``whose`` config)
        defines, naming the first difference."""
        diff = first_difference(test_task_identity(self.manifest["identity"]),
                                test_task_identity(store_identity(cfg_dict)), ignore=RUN_SEED)
        if diff:
            raise StoreError(f"store {self.root} holds other test tasks than {whose} config: "
                             f"{diff}; use a store collected with that config (only sim.domain "
                             "may differ): `interactron collect --test-only -c CONFIG` collects "
                             "its test tasks alone")

    def test_scenes(self) -> list[int]:
        """The scenes of this store's test split, in the world it was collected in."""
        return scene_ids(build(SimConfig, self.manifest["identity"]["sim"]), "test")

    def check_compatible(self, cfg_dict: dict[str, Any], whose: str,
                         other_world: bool = False) -> None:
        """Refuse a store whose frames, action trees or categories are not what ``cfg_dict``
        (``whose`` config) trains on; its scenes and tasks may be others, and with
        ``other_world`` its world seed too (more training scenes: ``train.extra_stores``)."""
        mine, theirs = self.manifest["identity"], store_identity(cfg_dict)
        for section, keys in COMPATIBLE.items():
            for key in keys:
                if other_world and f"{section}.{key}" == "sim.world_seed":
                    continue
                a, b = mine[section].get(key), theirs[section].get(key)
                if a != b:
                    raise StoreError(f"store {self.root} has {section}.{key} = {a!r} where "
                                     f"{whose} config has {b!r}; use a store collected with "
                                     "the same settings (only its scenes and tasks may differ)")

    def file(self, split: str, index: int) -> FramesFile:
        key = (split, index)
        if key not in self._files:
            path = unit_path(self.root, split, index)
            self._files[key] = FramesFile(self.verify(str(path.relative_to(self.root))))
        return self._files[key]

    def num_tasks(self, split: str) -> int:
        return int(self.counts[f"{split}_tasks"])

    def task(self, split: str, index: int) -> TaskRecord:
        f = self.file(split, index)
        return TaskRecord(f, f.array("transitions"), f.array("success"), f.array("poses"),
                          f.array("depth"), f.attrs)

    def pretrain_index(self) -> list[tuple[int, int]]:
        """(shard, row) of every pretraining frame, in frame order."""
        return [(s, r) for s, n in enumerate(self.manifest["pretrain_shards"]) for r in range(n)]

    def coco_path(self, name: str) -> Path:
        """COCO ground truth: 'pretrain', 'train_frame0' or 'test_frame0' (checked)."""
        return self.verify(f"coco/{name}.json")

    def close(self) -> None:
        for f in self._files.values():
            f.close()


MANIFEST_KEYS = {"format_version": int, "identity": dict, "categories": list, "counts": dict,
                 "pretrain_shards": list, "checksums": dict}


def read_manifest(path: Path) -> dict[str, Any]:
    """A store's manifest, checked (its seal, version and the entries readers use)."""
    try:
        manifest = read_json(path, MANIFEST_FIX)
    except DamagedFile as exc:
        raise StoreError(str(exc)) from None
    version = manifest.get("format_version")
    if version != FORMAT_VERSION:
        raise StoreError(f"store {path.parent} has format version {version}, this interactron "
                         f"reads {FORMAT_VERSION}; collect it again")
    bad = [k for k, tp in MANIFEST_KEYS.items() if not isinstance(manifest.get(k), tp)]
    identity = manifest["identity"] if isinstance(manifest.get("identity"), dict) else {}
    sections = [identity.get(section) for section in CURRENT]
    if bad or not all(isinstance(part, dict) for part in sections) or not isinstance(
            identity["sim"].get("image_size"), int):
        raise StoreError(f"{path} is damaged (entry {(bad or ['identity'])[0]} is missing or "
                         f"malformed); {MANIFEST_FIX}")
    lacks = [f"{section}.{key}" for section, keys in CURRENT.items() for key in keys
             if key not in identity[section]]
    if lacks:
        raise StoreError(older_layout(path, f"its identity lacks {lacks[0]}", path.parent))
    if not isinstance(manifest.get("coco_checksums"), dict):
        raise StoreError(older_layout(path, "it lists no checksums of its COCO files",
                                      path.parent))
    return manifest


@dataclass
class TaskRecord:
    """A stored task: its action tree and lazy access to each state's frame."""

    file: FramesFile
    transitions: np.ndarray
    success: np.ndarray
    poses: np.ndarray
    depth: np.ndarray
    attrs: dict[str, Any]

    @property
    def num_states(self) -> int:
        return len(self.poses)

    def frame(self, state: int) -> Frame:
        return self.file.frame(state)

    def follow(self, actions: list[int] | tuple[int, ...]) -> list[int]:
        """States visited by ``actions`` from the start (state 0 first)."""
        return follow(self.transitions, actions)


def coco_dict(categories: list[str], images: list[dict[str, Any]],
              truths: list[tuple[np.ndarray, ...]]) -> dict[str, Any]:
    """COCO ground truth; ``truths`` holds (boxes, categories, ids, areas) per image.

    Category id = category index + 1; ``area`` is the visible pixel count (as COCO's
    segment area), which decides small / medium / large.
    """
    anns = []
    for img, (boxes, cats, _, areas) in zip(images, truths, strict=True):
        for box, cat, area in zip(boxes, cats, areas, strict=True):
            x0, y0, x1, y1 = (float(v) for v in box)
            anns.append({"id": len(anns) + 1, "image_id": img["id"], "category_id": int(cat) + 1,
                         "bbox": [x0, y0, x1 - x0, y1 - y0], "area": float(area),
                         "iscrowd": 0})
    return {"images": images, "annotations": anns,
            "categories": [{"id": i + 1, "name": n} for i, n in enumerate(categories)]}


def code_version() -> str:
    """Package version plus the git commit when run from a checkout."""
    head = Path(__file__).resolve().parents[3] / ".git" / "HEAD"
    commit = ""
    try:
        ref = head.read_text().strip()
        if ref.startswith("ref: "):
            ref_path = head.parent / ref[5:]
            commit = ref_path.read_text().strip() if ref_path.exists() else ""
        else:
            commit = ref
    except OSError:
        pass
    return f"{__version__}+{commit[:10]}" if commit else __version__
