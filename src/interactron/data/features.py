"""Cache of the frozen detector's encoder outputs for every state of every stored task.

Meta-training adapts only the decoder and heads, so the backbone + encoder output of a frame
never changes: it is computed once per (detector, store) and kept on disk as memory-mapped
``.npy`` arrays, with the ground truth of every state in flat arrays, so that a training step
reads a task's frames without decoding a single image. A cache lives beside its detector
(``features/{store}-{store digest}/{split}``, one folder per store content), or, for a shipped
detector, which stays as shipped, under the user cache (:func:`cache_root`).
``meta.json`` is written last: a cache without it is incomplete. It is sealed and lists every
array file's SHA-256, checked when the cache is opened, so a damaged cache is named, never
read as features. One process builds a cache at a time; another one that needs it waits, then
reads it. A build checkpoints every minute: one killed part-way resumes where it stopped and
ends with the bytes of one that was not.
"""

from __future__ import annotations

import io
import json
import shutil
import time
import zipfile
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch import Tensor
from tqdm import tqdm

from interactron import atomic, cache_home
from interactron.allocator import release_freed_memory
from interactron.checkpoint import is_shipped
from interactron.data.datasets import target_from_frame
from interactron.data.store import Store, StoreError
from interactron.frames import TaskFrames
from interactron.integrity import DamagedFile, read_json, sealed_json, sha256
from interactron.locks import exclusive
from interactron.models.detr.detector import Detector

CACHE_VERSION = 1
TRIM_EVERY = 16  # batches between two releases of the freed memory to the kernel
CHECKPOINT_SECONDS = 60.0  # a killed build resumes from a checkpoint at most this old
PROGRESS = "progress.npz"  # in the build's .partial folder: how far it got


def cache_identity(detector_dir: Path, store: Store, dtype: str) -> dict[str, Any]:
    """What a cache depends on: the detector weights, the store's content and the dtype."""
    return {"version": CACHE_VERSION, "dtype": dtype,
            "detector": sha256(Path(detector_dir) / "model.safetensors"),
            "store_manifest": store.digest}


class FeatureCache:
    """Read access to one split's cache (memory-mapped)."""

    def __init__(self, directory: Path) -> None:
        self.dir = directory
        fix = f"delete {directory} and rerun: the cache is built again"
        try:
            self.meta = read_json(directory / "meta.json", fix)
        except DamagedFile as exc:
            raise StoreError(str(exc)) from None
        if not isinstance(self.meta.get("files"), dict):  # made before caches listed them
            raise StoreError(f"feature cache {directory} lists no checksums of its files (an "
                             f"older layout); {fix}")
        for name, digest in self.meta["files"].items():
            path = directory / name
            if not path.is_file() or sha256(path) != digest:
                raise StoreError(f"feature cache file {path} is missing or damaged (its SHA-256 "
                                 f"differs from meta.json's); {fix}")

        def load(name: str) -> np.ndarray:
            try:
                return np.load(directory / f"{name}.npy", mmap_mode="r")
            except (OSError, ValueError) as exc:
                raise StoreError(f"feature cache file {directory / name}.npy is damaged "
                                 f"({str(exc).splitlines()[0]}); {fix}") from None

        self.memory = load("memory")
        self.ref = load("ref") if (directory / "ref.npy").is_file() else None
        self.state_offsets, self.box_offsets = load("state_offsets"), load("box_offsets")
        self.boxes, self.labels = load("boxes"), load("labels")
        self.transitions = load("transitions")  # (S, 4) next state (task-local) per action
        self.depth: int = self.meta.get("depth", -1)
        states = self.meta.get("states")
        if (not isinstance(self.depth, int) or self.depth < 1 or len(self.memory) != states
                or len(self.state_offsets) < 1 or int(self.state_offsets[-1]) != states
                or len(self.transitions) != states or (self.ref is not None
                                                      and len(self.ref) != states)):
            raise StoreError(f"feature cache {directory} is damaged (its arrays do not fit "
                             f"its meta.json); {fix}")

    @property
    def num_tasks(self) -> int:
        return len(self.state_offsets) - 1

    def rows(self, task: int, states: list[int] | np.ndarray) -> np.ndarray:
        """Global rows of ``states`` of ``task``."""
        start, end = int(self.state_offsets[task]), int(self.state_offsets[task + 1])
        rows = start + np.asarray(states, dtype=np.int64)
        if (rows >= end).any():
            raise IndexError(f"task {task} has {end - start} states; asked for {states}")
        return rows

    def tree(self, task: int) -> np.ndarray:
        """The task's transition table: (states, 4) task-local next state per action."""
        return np.asarray(self.transitions[self.state_offsets[task]: self.state_offsets[task + 1]])

    def target(self, row: int) -> dict[str, Tensor]:
        a, b = int(self.box_offsets[row]), int(self.box_offsets[row + 1])
        return {"labels": torch.from_numpy(np.array(self.labels[a:b])),
                "boxes": torch.from_numpy(np.array(self.boxes[a:b]))}

    def gather(self, tasks: list[int], states: list[list[int]]) -> TaskFrames:
        """The cached frames of ``states[i]`` of ``tasks[i]`` (same count per task)."""
        rows = np.stack([self.rows(t, s) for t, s in zip(tasks, states, strict=True)])
        flat = rows.reshape(-1)
        order = np.argsort(flat)  # memmap fancy indexing wants sorted rows
        mem = np.empty((len(flat), *self.memory.shape[1:]), dtype=np.float32)
        mem[order] = self.memory[flat[order]]
        memory = torch.from_numpy(mem).reshape(*rows.shape, *self.memory.shape[1:])
        ref = None
        if self.ref is not None:
            r = np.asarray(self.ref[flat[order]], dtype=np.float32)
            out = np.empty_like(r)
            out[order] = r
            ref = torch.from_numpy(out).reshape(*rows.shape, *self.ref.shape[1:])
        targets = [[self.target(int(r)) for r in task_rows] for task_rows in rows]
        return TaskFrames(memory, ref, targets)


class ConcatCache:
    """Several caches of one split read as one: task ``k`` of the second follows the first's
    last task (``train.extra_stores``: more training tasks from other stores)."""

    def __init__(self, parts: list[FeatureCache]) -> None:
        if len({c.depth for c in parts}) != 1 or len({c.memory.shape[1:] for c in parts}) != 1:
            raise StoreError("the feature caches of " + ", ".join(str(c.dir) for c in parts)
                             + " differ in tree depth or token shape; train.extra_stores "
                             "takes stores collected and cached with the store's settings")
        self.parts, self.depth = parts, parts[0].depth
        self.starts = np.cumsum([0] + [c.num_tasks for c in parts])

    @property
    def num_tasks(self) -> int:
        return int(self.starts[-1])

    def locate(self, task: int) -> tuple[FeatureCache, int]:
        """The part holding ``task``, and the task's index there."""
        if not 0 <= task < self.num_tasks:
            raise IndexError(f"task {task} of {self.num_tasks}")
        part = int(np.searchsorted(self.starts, task, side="right")) - 1
        return self.parts[part], task - int(self.starts[part])

    def tree(self, task: int) -> np.ndarray:
        cache, local = self.locate(task)
        return cache.tree(local)

    def gather(self, tasks: list[int], states: list[list[int]]) -> TaskFrames:
        """:meth:`FeatureCache.gather` over the parts, the tasks in the order given."""
        where = [self.locate(t) for t in tasks]
        pieces, order = [], []
        for cache in self.parts:
            mine = [i for i, (c, _) in enumerate(where) if c is cache]
            if mine:
                pieces.append(cache.gather([where[i][1] for i in mine], [states[i] for i in mine]))
                order += mine
        back = torch.as_tensor(np.argsort(order))  # position in ``order`` of each task
        cat = lambda ts: None if ts[0] is None else torch.cat(ts)[back]  # noqa: E731
        targets = [t for p in pieces for t in p.targets]
        return TaskFrames(cat([p.memory for p in pieces]), cat([p.ref for p in pieces]),
                          [targets[int(j)] for j in back])


def cache_root(detector_dir: str | Path) -> Path:
    """Where the caches of a detector go: beside it (``features/``), or for a shipped detector
    (``checkpoints/``, left as shipped) under the user cache, per detector digest."""
    d = Path(detector_dir)
    if is_shipped(d):
        return cache_home() / "features" / sha256(d / "model.safetensors")[:16]
    return d / "features"


def cache_dir(root: str | Path, store: Store, split: str) -> Path:
    """One folder per store content (its folder name and digest), one per split, in ``root``."""
    return Path(root) / f"{store.root.resolve().name}-{store.digest[:12]}" / split


def find_cache(detector_dir: str | Path, store: Store, split: str, dtype: str) -> Path:
    """The folder of a detector's cache of ``split``: where it is or will be built; used,
    never written, where it holds the same content: the user cache of a detector with the
    same weights (a copy of a shipped one, as ``reproduce`` makes)."""
    root, identity = cache_root(detector_dir), cache_identity(Path(detector_dir), store, dtype)
    directory = cache_dir(root, store, split)
    same_weights = cache_dir(cache_home() / "features" / identity["detector"][:16], store, split)
    if not cache_is_fresh(directory, identity) and cache_is_fresh(same_weights, identity):
        return same_weights
    return directory


def cache_is_fresh(directory: Path, identity: dict[str, Any]) -> bool:
    """Whether ``directory`` holds a complete cache made with ``identity`` (a damaged
    ``meta.json`` is said so when the cache is opened)."""
    meta = directory / "meta.json"
    if not meta.is_file():
        return False
    try:
        held = read_json(meta, "")
    except DamagedFile:
        return True  # FeatureCache names it
    # one of an older layout (no checksums of its files) is stale: it is built again
    return held.get("identity") == identity and isinstance(held.get("files"), dict)


def cache_lock(directory: Path) -> Path:
    """The folder whose lock a build of the cache ``directory`` holds: one a split, so that
    the splits of one store build at once, one core each, and each split has one builder."""
    return directory.with_name(directory.name + ".lock")


def partial(directory: Path) -> Path:
    """Where the cache ``directory`` is built, and renamed to ``directory`` once complete."""
    return directory.with_name(directory.name + ".partial")


def build_cache(detector: Detector, detector_dir: str | Path, store: Store, split: str,
                dtype: str = "float16", batch_size: int = 64, progress: bool = True
                ) -> FeatureCache:
    """Open the split's cache, computing it first if it is missing or stale (one process at
    a time: another that builds it is waited for)."""
    directory = find_cache(detector_dir, store, split, dtype)
    identity = cache_identity(Path(detector_dir), store, dtype)
    if cache_is_fresh(directory, identity):
        return FeatureCache(directory)
    with exclusive(cache_lock(directory), "the feature cache", wait=True):
        if cache_is_fresh(directory, identity):  # built by the process waited for
            return FeatureCache(directory)
        try:
            return _build(detector, directory, identity, store, split, dtype, batch_size,
                          progress)
        except OSError as exc:  # numpy's writes (a full disk) name no file: name the folder
            if exc.filename is not None:
                raise
            raise OSError(exc.errno, exc.strerror, str(partial(directory))) from exc


@torch.no_grad()
def _build(detector: Detector, directory: Path, identity: dict[str, Any], store: Store,
           split: str, dtype: str, batch_size: int, progress: bool) -> FeatureCache:
    if directory.exists():
        shutil.rmtree(directory)
    tmp = partial(directory)
    started = time.perf_counter()
    n_tasks = store.num_tasks(split)
    counts, transitions = [], []  # every task's size and tree, read without its frames
    for t in range(n_tasks):
        task = store.task(split, t)
        counts.append(task.num_states)
        transitions.append(np.asarray(task.transitions, dtype=np.int32))
    state_offsets = np.concatenate([[0], np.cumsum(counts)]).astype(np.int64)
    total = int(state_offsets[-1])
    was_training = detector.training
    detector.eval()
    probe = detector.encode(torch.zeros(1, 3, store.image_size, store.image_size))
    shapes = {k: (total, *probe[k].shape[1:]) for k in ("memory", "ref") if k in probe}
    key = json.dumps({"identity": identity, "states": total, "batch_size": batch_size,
                      "shapes": shapes}, sort_keys=True)
    done = _progress(tmp, key)
    arrays = _reopen(tmp, shapes) if done else None
    if done is None or arrays is None:  # nothing to resume: start afresh
        if tmp.exists():
            shutil.rmtree(tmp)
        tmp.mkdir(parents=True)
        arrays = {k: np.lib.format.open_memmap(tmp / f"{k}.npy", "w+",
                                               np.dtype(dtype if k == "memory" else np.float32),
                                               shape) for k, shape in shapes.items()}
        done = {"rows": 0, "boxes": [], "labels": [], "box_counts": []}
    memory, ref = arrays["memory"], arrays.get("ref")
    boxes, labels, box_counts = done["boxes"], done["labels"], done["box_counts"]
    pending: list[np.ndarray] = []
    row = done["rows"]
    start = int(np.searchsorted(state_offsets, row, side="right")) - 1  # the task of row
    checkpointed = time.monotonic()

    def flush() -> None:
        nonlocal row
        images = torch.from_numpy(np.stack(pending))
        out = detector.encode(detector.preprocess(images))
        memory[row: row + len(pending)] = out["memory"].numpy().astype(dtype)
        if ref is not None:
            ref[row: row + len(pending)] = out["ref"].numpy()
        row += len(pending)
        pending.clear()
        if (row // batch_size) % TRIM_EVERY == 0:
            release_freed_memory()  # else the freed batches stay resident (allocator.py)

    resumed = f" (resumed at {row})" if row else ""
    bar = tqdm(total=total, initial=row, desc=f"caching {split} features{resumed}",
               unit="frame", disable=not progress)
    for t in range(start, n_tasks):
        task = store.task(split, t)
        for s in range(row - int(state_offsets[t]) if t == start else 0, task.num_states):
            frame = task.frame(s)
            tgt = target_from_frame(frame, store.image_size)
            boxes.append(tgt["boxes"].numpy())
            labels.append(tgt["labels"].numpy())
            box_counts.append(len(frame.categories))
            pending.append(np.asarray(frame.rgb))
            if len(pending) == batch_size:
                flush()
                bar.update(batch_size)
                if time.monotonic() - checkpointed >= CHECKPOINT_SECONDS:
                    _checkpoint(tmp, key, arrays, boxes, labels, box_counts)
                    checkpointed = time.monotonic()
    if pending:
        bar.update(len(pending))
        flush()
    bar.close()
    for a in arrays.values():
        a.flush()
    np.save(tmp / "state_offsets.npy", state_offsets)
    np.save(tmp / "box_offsets.npy",
            np.concatenate([[0], np.cumsum(box_counts)]).astype(np.int64))
    np.save(tmp / "boxes.npy", np.concatenate(boxes).astype(np.float32).reshape(-1, 4))
    np.save(tmp / "labels.npy", np.concatenate(labels).astype(np.int64))
    np.save(tmp / "transitions.npy", np.concatenate(transitions).reshape(total, -1))
    (tmp / PROGRESS).unlink(missing_ok=True)
    depth = int(store.manifest["identity"]["collect"]["depth"])
    files = {p.name: sha256(p) for p in sorted(tmp.glob("*.npy"))}
    atomic.write_bytes(tmp / "meta.json", sealed_json(
        {"identity": identity, "split": split, "states": total, "depth": depth, "files": files,
         "seconds": time.perf_counter() - started}))
    tmp.rename(directory)
    detector.train(was_training)
    release_freed_memory()
    return FeatureCache(directory)


def _checkpoint(tmp: Path, key: str, arrays: dict[str, np.ndarray], boxes: list[np.ndarray],
                labels: list[np.ndarray], box_counts: list[int]) -> None:
    """Record how far a build got, after its feature rows are on disk: the ground truth of
    every state encoded so far (one box count a state), so that a killed build resumes there."""
    for a in arrays.values():
        a.flush()
    buffer = io.BytesIO()
    np.savez(buffer, key=np.array(key),
             boxes=np.concatenate(boxes).astype(np.float32).reshape(-1, 4),
             labels=np.concatenate(labels).astype(np.int64),
             box_counts=np.asarray(box_counts, dtype=np.int64))
    atomic.write_bytes(tmp / PROGRESS, buffer.getvalue())


def _reopen(tmp: Path, shapes: dict[str, tuple[int, ...]]) -> dict[str, np.ndarray] | None:
    """The feature arrays of a killed build, open for writing, or None where one is missing
    or of another shape."""
    try:
        arrays = {k: np.load(tmp / f"{k}.npy", mmap_mode="r+") for k in shapes}
    except (OSError, ValueError):
        return None
    return arrays if all(a.shape == shapes[k] for k, a in arrays.items()) else None


def _progress(tmp: Path, key: str) -> dict[str, Any] | None:
    """What a killed build of the same cache (``key``: identity, size, batch) left in ``tmp``,
    or None where there is nothing to resume (no checkpoint, another build's, unreadable)."""
    try:
        with np.load(tmp / PROGRESS, allow_pickle=False) as f:
            if str(f["key"]) != key:
                return None
            counts = f["box_counts"].tolist()
            boxes, labels = f["boxes"], f["labels"]
    except (OSError, ValueError, KeyError, EOFError, zipfile.BadZipFile):
        return None
    if not counts or sum(counts) != len(labels) or len(boxes) != len(labels):
        return None
    return {"rows": len(counts), "boxes": [boxes], "labels": [labels], "box_counts": counts}
