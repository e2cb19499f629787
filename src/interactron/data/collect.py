"""`interactron collect`: pretraining frames and tasks (start pose + full action tree).

Work is split into units (a pretraining shard of one scene, or one task), each a pure function
of the config seed and its index. Worker processes render a unit into the bytes of its file;
the collecting process alone (holding the store's lock) writes it atomically and appends its
SHA-256 to ``units.sha256``. A rerun keeps the units whose file matches that log (made for the
same config) and renders the others again, so a killed collection resumes and a damaged, stray
or deleted file is never adopted; a complete store whose files no longer match its manifest is
repaired the same way. The manifest is written last. A unit whose rendering raises is retried
on a fresh simulator (``collect.max_retries``). ``shard=(i, n)`` renders only the units with
index % n == i, for :func:`interactron.data.shards.merge_stores`. Workers die with the
collecting process.
"""

from __future__ import annotations

import contextlib
import hashlib
import json
import multiprocessing as mp
import os
import signal
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from tqdm import tqdm

from interactron import atomic
from interactron.config import Config, build
from interactron.data.store import (
    FORMAT_VERSION,
    MANIFEST_FIX,
    SPLITS,
    FramesFile,
    StoreError,
    atomic_write_json,
    coco_dict,
    code_version,
    first_difference,
    frames_file_bytes,
    keyed_identity,
    read_manifest,
    sha256,
    store_identity,
    unit_path,
)
from interactron.data.tree import build_tree
from interactron.integrity import DamagedFile, read_json, sha256_bytes
from interactron.locks import exclusive
from interactron.sim import Action, Observation, Pose, Simulator, make_simulator, scene_ids

SPLIT_CODE = {"pretrain": 0, "train": 1, "test": 2}
SHARD_RECORD = "shard.json"  # written last in a shard's directory: the shard is complete
UNIT_LOG = "units.sha256"  # `sha256sum -c` format, after a header naming the config's key
# Testing hook: "split:index:times" makes the rendering of that unit raise its first `times`
# attempts in a worker, as a crashing simulator would.
FAULT_ENV = "INTERACTRON_FAULT_SIM_CRASH"
Shard = tuple[int, int]  # (i, n): the units with index % n == i


class CollectionError(RuntimeError):
    """Collection cannot go on (e.g. no start pose satisfies the config)."""


@dataclass(frozen=True)
class Unit:
    """One file of the store: a pretraining shard (frames of one scene) or one task."""

    split: str
    index: int
    scene: int
    first_frame: int = 0  # pretraining: global index of the shard's first frame
    num_frames: int = 1


def plan_units(cfg: Config) -> list[Unit]:
    """Every unit of a collection, ordered by scene so a worker rebuilds scenes rarely."""
    units: list[Unit] = []
    train_scenes = scene_ids(cfg.sim, "train")
    per_scene = np.full(len(train_scenes), cfg.collect.n_pretrain_frames // len(train_scenes))
    per_scene[: cfg.collect.n_pretrain_frames % len(train_scenes)] += 1
    frame = 0
    for scene, count in zip(train_scenes, per_scene.tolist(), strict=True):
        for start in range(0, count, cfg.collect.pretrain_shard_frames):
            n = min(cfg.collect.pretrain_shard_frames, count - start)
            units.append(Unit("pretrain", len(units), scene, frame, n))
            frame += n
    for split, count in (("train", cfg.collect.n_train_tasks), ("test", cfg.collect.n_test_tasks)):
        scenes = scene_ids(cfg.sim, split)
        for i in range(count):
            units.append(Unit(split, i, scenes[int(_rng(cfg, split, i).integers(len(scenes)))]))
    return sorted(units, key=lambda u: (u.scene, SPLIT_CODE[u.split], u.index))


def _rng(cfg: Config, split: str, index: int) -> np.random.Generator:
    return np.random.default_rng([cfg.seed, SPLIT_CODE[split], index])


def offset_start(sim: Simulator, offset: list[str], rng: np.random.Generator
                 ) -> tuple[Pose, Observation] | None:
    """``collect.start_offset`` taken from the simulator's current (good) view: each ``back`` a
    MoveBack, each ``turn`` one rotation to the side drawn once here; the pose reached and its
    frame, or None where a move is blocked or the frame shows no object. The tree of the task
    that starts there holds the way back (the reverse moves), since the offset is no longer
    than its depth."""
    side = Action.ROTATE_LEFT if rng.integers(2) else Action.ROTATE_RIGHT
    for move in offset:
        if not sim.step(Action.MOVE_BACK if move == "back" else side):
            return None
    obs = sim.observe()
    return (sim.pose, obs) if obs.num_objects >= 1 else None


def find_view(sim: Simulator, scene: int, rng: np.random.Generator, cfg: Config,
              offset: list[str] | None = None) -> tuple[int, Pose, Observation]:
    """A random episode and pose of ``scene`` showing at least ``min_objects`` objects, or,
    with an ``offset`` (a task's ``collect.start_offset``), the pose that offset leads to from
    such a view."""
    tries = cfg.collect.max_pose_tries
    for attempt in range(tries):
        if attempt % 25 == 0:  # re-shuffle the objects every few poses
            episode = int(rng.integers(1 << 31))
            sim.reset(scene, episode)
        pose = sim.sample_pose(rng)
        sim.teleport(pose)
        obs = sim.observe()
        if obs.num_objects < cfg.collect.min_objects:
            continue
        if not offset:
            return episode, pose, obs
        start = offset_start(sim, offset, rng)
        if start is not None:
            return episode, *start
    raise CollectionError(
        f"scene {scene}: no view with >= {cfg.collect.min_objects} visible objects"
        + (f" and a free start offset {offset}" if offset else "") + f" in {tries} random "
        "poses; lower collect.min_objects or raise sim.clutter")


def collect_task(sim: Simulator, cfg: Config, unit: Unit) -> tuple[list[Observation], dict, dict]:
    """Render a task: a start view and every distinct state of its action tree."""
    rng = _rng(cfg, unit.split, unit.index)
    rng.integers(1)  # the draw plan_units used for the scene
    episode, start, first = find_view(sim, unit.scene, rng, cfg, cfg.collect.start_offset)

    def step(pose: Pose, action: Action) -> Pose | None:
        sim.teleport(pose)
        return sim.pose if sim.step(action) else None

    tree = build_tree(start, cfg.collect.depth, step)
    frames = [first]
    for pose in tree.poses[1:]:
        if not sim.teleport(pose):
            raise CollectionError(f"tree pose {pose} of task {unit.index} is not free")
        frames.append(sim.observe())
    arrays = {"poses": np.array([p.as_array() for p in tree.poses]),
              "transitions": tree.transitions, "success": tree.success, "depth": tree.depth}
    meta = {"split": unit.split, "index": unit.index, "scene": unit.scene, "episode": episode,
            "depth_limit": cfg.collect.depth}
    return frames, arrays, meta


def collect_pretrain(sim: Simulator, cfg: Config, unit: Unit
                     ) -> tuple[list[Observation], dict, dict]:
    """Render a pretraining shard: frames of one scene, objects re-shuffled for every frame."""
    frames, poses, episodes = [], [], []
    for k in range(unit.num_frames):
        rng = _rng(cfg, "pretrain", unit.first_frame + k)
        episode, pose, obs = find_view(sim, unit.scene, rng, cfg)
        frames.append(obs)
        poses.append(pose.as_array())
        episodes.append(episode)
    arrays = {"poses": np.array(poses).reshape(-1, 3), "episodes": np.array(episodes, np.int64)}
    meta = {"split": "pretrain", "index": unit.index, "scene": unit.scene,
            "first_frame": unit.first_frame}
    return frames, arrays, meta


_WORKER: dict[str, Any] = {}


class SimulatorCrash(RuntimeError):
    """A crash injected through ``INTERACTRON_FAULT_SIM_CRASH`` (testing hook)."""


def _injected_crash(unit: Unit) -> None:
    spec = os.environ.get(FAULT_ENV)
    if not spec:
        return
    split, index, times = spec.split(":")
    key = (split, int(index))
    if (unit.split, unit.index) == key:
        crashes = _WORKER.setdefault("crashes", {})
        crashes[key] = crashes.get(key, 0) + 1
        if crashes[key] <= int(times):
            raise SimulatorCrash(f"injected crash {crashes[key]} of {times} ({FAULT_ENV})")


def _die_with(parent: int) -> None:
    """In a worker: be killed when ``parent`` (the collecting process) dies, even by
    ``kill -9`` (Linux ``PR_SET_PDEATHSIG``); exit now if it is already gone."""
    with contextlib.suppress(OSError, AttributeError):
        import ctypes

        ctypes.CDLL(None, use_errno=True).prctl(1, signal.SIGKILL)  # PR_SET_PDEATHSIG
    if os.getppid() != parent:
        os._exit(1)


def _init_worker(cfg_dict: dict[str, Any], parent: int | None = None) -> None:
    if parent is not None:
        _die_with(parent)
    cfg = build(Config, cfg_dict)
    _WORKER.update(cfg=cfg, parent=parent, sim=make_simulator(cfg.sim), crashes={})


def _render(unit: Unit) -> tuple[list[Observation], dict, dict]:
    """Render ``unit``, retrying on a fresh simulator when the simulator fails."""
    cfg = _WORKER["cfg"]
    make = collect_pretrain if unit.split == "pretrain" else collect_task
    tries = cfg.collect.max_retries + 1
    for attempt in range(tries):
        try:
            _injected_crash(unit)
            return make(_WORKER["sim"], cfg, unit)
        except CollectionError:  # the config's fault: a retry would render the same
            raise
        except Exception as exc:
            with contextlib.suppress(Exception):
                _WORKER["sim"].close()
            _WORKER["sim"] = make_simulator(cfg.sim)
            if attempt == tries - 1:
                text = (str(exc).strip().splitlines() or [""])[0]
                raise CollectionError(
                    f"{unit.split} unit {unit.index} (scene {unit.scene}) failed {tries} times, "
                    f"last with {type(exc).__name__}: {text}; rerun to resume (finished units "
                    "are kept) or raise collect.max_retries") from None
    raise AssertionError("unreachable")


def _run_unit(unit: Unit) -> tuple[Unit, bytes, int]:
    """Render one unit in this worker; returns (unit, the bytes of its file, frames)."""
    parent = _WORKER.get("parent")
    if parent is not None and os.getppid() != parent:  # orphaned: nobody to write it
        os._exit(1)
    cfg = _WORKER["cfg"]
    frames, arrays, meta = _render(unit)
    return unit, frames_file_bytes(frames, meta, arrays, cfg.collect.image_format,
                                   cfg.collect.image_quality), len(frames)


def identity_key(identity: dict[str, Any]) -> str:
    """A short digest of a store identity (the header of :data:`UNIT_LOG`)."""
    return hashlib.sha256(json.dumps(keyed_identity(identity), sort_keys=True).encode()
                          ).hexdigest()[:16]


def read_unit_log(root: Path, identity: dict[str, Any]) -> dict[str, str]:
    """The unit files (relative path -> SHA-256) the log says were written for ``identity``;
    lines a kill cut short, and a log of another config, vouch for nothing."""
    path = root / UNIT_LOG
    if not path.is_file():
        return {}
    lines = path.read_bytes().decode("utf-8", "replace").splitlines()
    if not lines or lines[0] != f"# interactron store {identity_key(identity)}":
        return {}
    out = {}
    for line in lines[1:]:
        digest, _, rel = line.partition("  ")
        if len(digest) == 64 and rel.endswith(".h5"):
            out[rel] = digest
    return out


def write_unit_log(root: Path, identity: dict[str, Any], entries: dict[str, str]) -> None:
    """Start the log afresh with ``entries`` (atomically)."""
    body = "".join(f"{d}  {rel}\n" for rel, d in sorted(entries.items()))
    atomic.write_bytes(root / UNIT_LOG,
                       f"# interactron store {identity_key(identity)}\n{body}".encode())


def _recorded(path: Path, fix: str) -> dict[str, Any]:
    """A store's or shard's record (manifest, shard.json or progress.json), checked."""
    if path.name == "manifest.json":
        return read_manifest(path)
    try:
        record = read_json(path, fix)
    except DamagedFile as exc:
        raise StoreError(str(exc)) from None
    if not isinstance(record.get("identity"), dict):
        raise StoreError(f"{path} is damaged (no identity entry); {fix}")
    return record


def _check_progress(cfg: Config, root: Path, shard: Shard | None = None) -> None:
    """Refuse to mix configs (or shards) in one store; record the config of a new one."""
    identity = store_identity(cfg.to_dict())
    for name in ("manifest.json", SHARD_RECORD, "progress.json"):
        path = root / name
        if path.is_file():
            fix = (MANIFEST_FIX if name == "manifest.json" else
                   f"delete {name} and rerun the same command (finished units are kept)")
            recorded = _recorded(path, fix)
            if recorded.get("format_version") != FORMAT_VERSION:
                raise StoreError(f"{root} holds a store of format {recorded.get('format_version')}"
                                 f" (this interactron writes {FORMAT_VERSION}); use a new --out")
            diff = first_difference(keyed_identity(recorded["identity"]),
                                    keyed_identity(identity))
            if diff:
                raise StoreError(f"{root} holds a collection with another config ({diff}); "
                                 "use a new --out or the original config")
            held = tuple(recorded["shard"]) if recorded.get("shard") else None
            if held != shard:
                what = lambda s: f"shard {s[0]}/{s[1]}" if s else "a whole store"  # noqa: E731
                raise StoreError(f"{root} holds {what(held)}, not {what(shard)}; use a new "
                                 "--out")
            return
    root.mkdir(parents=True, exist_ok=True)
    atomic_write_json(root / "progress.json", {"format_version": FORMAT_VERSION,
                                               "identity": identity, "shard": shard,
                                               "code_version": code_version()})


def collect(cfg: Config, root: str | Path | None = None, workers: int | None = None,
            progress: bool = True, shard: Shard | None = None) -> dict[str, Any]:
    """Collect (finish collecting, or repair) the store for ``cfg``; returns the manifest (for
    a ``shard`` (i, n): the shard's record, see :func:`finish_shard`). One collection at a
    time writes a store: another one is refused, naming it."""
    root = Path(root or cfg.store)
    if shard is not None and not 0 <= shard[0] < shard[1]:
        raise StoreError(f"shard {shard[0]}/{shard[1]} does not exist; use I/N with 0 <= I < N")
    if not (root / ("manifest.json" if shard is None else SHARD_RECORD)).is_file():
        # one there is work for: a backend that cannot start (AI2-THOR without its Unity
        # build) says so before anything is written, leaving no store behind
        make_simulator(cfg.sim).close()
    with exclusive(root, "store"):
        return _collect(cfg, root, workers, progress, shard)


def damaged_files(root: Path, record: dict[str, Any]) -> list[str]:
    """The files a complete store's (or shard's) record lists that are missing or differ."""
    listed = {**record["checksums"], **record.get("coco_checksums", {})}
    return [rel for rel, digest in sorted(listed.items())
            if not (root / rel).is_file() or sha256(root / rel) != digest]


def _collect(cfg: Config, root: Path, workers: int | None, progress: bool,
             shard: Shard | None) -> dict[str, Any]:
    _check_progress(cfg, root, shard)
    identity = store_identity(cfg.to_dict())
    done = root / ("manifest.json" if shard is None else SHARD_RECORD)
    previous = None
    if done.is_file():
        previous = (_recorded(done, MANIFEST_FIX), done.read_bytes())
        bad = damaged_files(root, previous[0])
        if not bad:
            return previous[0]
        # a repair: the log vouches for what the record did, less what no longer matches
        write_unit_log(root, identity, {rel: d for rel, d in previous[0]["checksums"].items()
                                        if rel not in bad})
        done.unlink()
    for tmp in [*root.glob(".*.tmp"), *root.glob("*/.*.tmp")]:  # leftovers of a killed run
        tmp.unlink()
    units = [u for u in plan_units(cfg) if shard is None or u.index % shard[1] == shard[0]]
    logged = read_unit_log(root, identity)
    kept = {rel: d for rel, d in logged.items()
            if (root / rel).is_file() and sha256(root / rel) == d}
    rel_of = lambda u: str(unit_path(root, u.split, u.index).relative_to(root))  # noqa: E731
    todo = [u for u in units if rel_of(u) not in kept]  # missing, damaged or not logged
    if kept != logged or not (root / UNIT_LOG).is_file():
        write_unit_log(root, identity, kept)
    workers = cfg.collect.workers if workers is None else workers
    if todo and workers > 0 and previous is not None:  # a repair: the backend that cannot
        make_simulator(cfg.sim).close()  # start fails here, not in workers the pool respawns
    t0 = time.perf_counter()
    bar = tqdm(total=len(units), initial=len(units) - len(todo), unit="file", disable=not progress,
               desc=f"collect {root.name}", dynamic_ncols=True)
    frames = 0
    if workers == 0:
        _init_worker(cfg.to_dict())
        results = map(_run_unit, todo)
    else:
        pool = mp.get_context("spawn").Pool(workers, _init_worker, (cfg.to_dict(), os.getpid()))
        results = pool.imap_unordered(_run_unit, todo, chunksize=1)
    try:
        with open(root / UNIT_LOG, "a") as log:
            for unit, data, n in results:  # only this process writes the store
                path = unit_path(root, unit.split, unit.index)
                atomic.write_bytes(path, data)
                kept[rel_of(unit)] = sha256_bytes(data)
                log.write(f"{kept[rel_of(unit)]}  {rel_of(unit)}\n")
                log.flush()
                frames += n
                bar.update(1)
                bar.set_postfix(fps=f"{frames / (time.perf_counter() - t0):.1f}")
    finally:
        bar.close()
        if workers == 0:
            _WORKER.pop("sim").close()
        else:
            pool.terminate()
    write_unit_log(root, identity, kept)  # in path order, whatever order units came in
    if shard is not None:
        return finish_shard(cfg, root, units, shard, kept)
    return finalize(cfg, root, units, time.perf_counter() - t0, kept, previous)


def _checked(root: Path, units: list[Unit], logged: dict[str, str]) -> dict[str, str]:
    """Every unit's SHA-256, as written: a file that changed since is refused."""
    out = {}
    for u in units:
        path = unit_path(root, u.split, u.index)
        rel = str(path.relative_to(root))
        if not path.is_file() or sha256(path) != logged.get(rel):
            raise StoreError(f"{path} changed or went missing while the store was being "
                             "collected; rerun the same command (it renders it again)")
        out[rel] = logged[rel]
    return out


def finish_shard(cfg: Config, root: Path, units: list[Unit], shard: Shard,
                 logged: dict[str, str]) -> dict[str, Any]:
    """Write the shard's record (last: it marks the shard complete): its config, which shard
    it is and the checksum of each of its unit files (as written: ``logged``)."""
    record = {"format_version": FORMAT_VERSION, "identity": store_identity(cfg.to_dict()),
              "config": cfg.to_dict(), "shard": list(shard), "code_version": code_version(),
              "checksums": _checked(root, units, logged)}
    atomic_write_json(root / SHARD_RECORD, record)
    return record


VOLATILE_MANIFEST = ("code_version", "collect_seconds_last_run")  # say nothing of the content


def finalize(cfg: Config, root: Path, units: list[Unit], seconds: float,
             logged: dict[str, str], previous: tuple[dict[str, Any], bytes] | None = None
             ) -> dict[str, Any]:
    """Write the COCO ground truth and the manifest (last: it marks the store complete), with
    every unit's checksum as written (``logged``) and every COCO file's. A repaired store of
    unchanged content keeps its ``previous`` manifest (parsed, bytes) byte for byte, and so
    its digest and the feature caches made from it."""
    from interactron.sim.bullet.assets import category_names

    categories = (category_names(cfg.sim.twin_pairs, cfg.sim.extra_categories,
                                 cfg.sim.detail_pairs)
                  if cfg.sim.backend == "bullet" else _thor_categories())
    size = cfg.sim.image_size
    checksums, counts, coco_checksums = _checked(root, units, logged), {}, {}
    shards: list[int] = []
    for split in SPLITS:
        ordered = sorted((u for u in units if u.split == split), key=lambda u: u.index)
        images, truths, n_frames = [], [], 0
        for u in ordered:
            path = unit_path(root, split, u.index)
            f = FramesFile(path)
            n = len(f)
            n_frames += n
            rows = range(n) if split == "pretrain" else range(1)
            for r in rows:
                image_id = (u.first_frame + r if split == "pretrain" else u.index) + 1
                images.append({"id": image_id, "width": size, "height": size,
                               "file_name": f"{path.relative_to(root)}#{r}"})
                truths.append(f.truth(r))
            if split == "pretrain":
                shards.append(n)
            f.close()
        name = "pretrain" if split == "pretrain" else f"{split}_frame0"
        coco = json.dumps(coco_dict(categories, images, truths), indent=1,
                          sort_keys=True).encode()
        atomic.write_bytes(root / "coco" / f"{name}.json", coco)
        coco_checksums[f"coco/{name}.json"] = sha256_bytes(coco)
        counts[f"{split}_frames"] = n_frames
        if split != "pretrain":
            counts[f"{split}_tasks"] = len(ordered)
        key = "pretrain_objects" if split == "pretrain" else f"{split}_frame0_objects"
        counts[key] = int(sum(len(t[0]) for t in truths))
    manifest = {"format_version": FORMAT_VERSION, "identity": store_identity(cfg.to_dict()),
                "code_version": code_version(), "categories": categories, "counts": counts,
                "pretrain_shards": shards, "checksums": checksums,
                "coco_checksums": coco_checksums,
                "bytes": int(sum((root / p).stat().st_size for p in checksums)),
                "collect_seconds_last_run": round(seconds, 1)}
    if previous is not None and _same_content(previous[0], manifest):
        atomic.write_bytes(root / "manifest.json", previous[1])
        return previous[0]
    atomic_write_json(root / "manifest.json", manifest)
    return manifest


def _same_content(previous: dict[str, Any], manifest: dict[str, Any]) -> bool:
    """Whether a repaired store's new manifest says what its previous one said."""
    keys = (set(previous) | set(manifest)) - set(VOLATILE_MANIFEST)
    return all(previous.get(k) == manifest.get(k) for k in keys)


def _thor_categories() -> list[str]:
    from interactron.sim.thor import THOR_CATEGORIES

    return list(THOR_CATEGORIES)
