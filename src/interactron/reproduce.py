"""`interactron reproduce`: the whole study in one command, stage by stage.

collect → detector (pretrain, or the shipped checkpoint) → feature caches → train every method
for every seed → evaluations and ablations → report. Each stage is keyed by a hash of what
determines its result (the config without paths and logging cadence, and the digests of the
store and detector it reads); a stage whose output exists with the same key is skipped, and a
stage killed half-way resumes (collection and training resume from their own checkpoints).
``stages.json`` in the output directory records how long each stage took (the budget).
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import shutil
import time
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any, Protocol

from interactron import atomic
from interactron.checkpoint import SHIPPED, read_config, read_meta
from interactron.config import (
    LAYOUT_2_PLACE,
    WHERE_AND_HOW_OFTEN,
    Config,
    added_at,
    fields_of_role,
    load_config,
    trained_under,
    value_at,
)
from interactron.data.store import Store, StoreError, keyed_identity, store_identity
from interactron.integrity import read_json, sealed_json, sha256
from interactron.locks import exclusive
from interactron.methods import TRAINABLE
from interactron.pretrain import mixture_worlds
from interactron.runlog import read_log

ROOT = Path(__file__).resolve().parents[2]
PRESETS = {"cpu": ROOT / "configs" / "cpu.yaml", "smoke": ROOT / "configs" / "smoke.yaml",
           "local": ROOT / "configs" / "local.yaml", "mixed": ROOT / "configs" / "mixed.yaml"}
ABLATIONS = ("no-train-at-test", "tent", "pseudo-label", "view-teacher", "repeated-first-frame",
             "levers", "transfer", "frames", "headroom", "in-domain")
# scenes outside the test split, each a store of its own: "val" chooses hyper-parameters and
# checkpoints, "holdout" is read by the report only (configs/cpu_val.yaml, cpu_holdout.yaml)
OTHER_SCENES = ("val", "holdout")
# the longer trajectories of paper Table 4
FRAMES = {"cpu": (7, 9), "smoke": (4,), "local": (7, 9), "mixed": (7, 9)}
# training tasks of their deeper stores (0 = the preset's count): at the cpu preset a task's
# depth-6 tree (7 frames) holds ~4.8x the frames of its depth-4 one, a depth-8 tree ~21x
FRAMES_TASKS = {"cpu": 200, "smoke": 2, "local": 200, "mixed": 200}
BASELINE_STEPS = fields_of_role("baseline")  # the test-time baselines' knobs: training never
# reads them (but the view teacher's under options.view_prior, see identity), evaluations use
# the preset's whatever the checkpoint says
TEST_ONLY = fields_of_role("test_time")  # what evaluation alone reads (adapt.at_test)
# the parts of a config that change no number: where things go, how often to log, threads
VOLATILE = set(WHERE_AND_HOW_OFTEN)
# keys added since stages were keyed, at the value every earlier run had: left out of the key
# there, so adding them moves no finished stage's key (the authors' architecture options, the
# Algorithm-1 forms every run before them was trained with, the mixed pretraining, the control;
# the world settings, which store_identity leaves out too)
ADDED_AT = added_at()
KEYED_LAYOUT = 2  # the layout whose names (and version) a training identity keeps: the moves
# of layout 3 (the baselines' sections) changed no number, so they move no key


class ReproduceError(RuntimeError):
    """A stage cannot run (e.g. an output directory holds a run of another config)."""


STAGES_FIX = "delete it and rerun: finished stages are found again (their times are lost)"
EVAL_FIX = "delete it and rerun: that evaluation is made again"
METRICS_FIX = "delete it and rerun: the run's final evaluation is made again"
CACHE_FIX = "delete the cache's folder and rerun: it is built again"


def identity(cfg: Config) -> dict[str, Any]:
    """The config without its volatile parts (paths, cadence, threads) and without what only
    evaluation reads (``adapt.at_test`` and the test-time baselines' knobs, but the view
    teacher's where the view prior trains with them)."""
    out = cfg.to_dict()
    out["sim"] = keyed_identity(store_identity(out))["sim"]  # the added world settings: left
    # out at the value every earlier run had
    for dotted, option in trained_under().items():  # test-time knobs training reads too: keyed
        if value_at(cfg, option):  # under their layout-2 names (adapt.view_threshold ...)
            section, key = LAYOUT_2_PLACE[dotted].split(".")
            out[section][key] = value_at(cfg, dotted)
    for section in {d.split(".")[0] for d in BASELINE_STEPS}:  # read at test time only
        out.pop(section)
    for dotted, value in ADDED_AT.items():
        section, key = dotted.split(".")
        if out[section].get(key, value) == value:
            out[section].pop(key, None)
    out["version"] = KEYED_LAYOUT
    for dotted in (*VOLATILE, *TEST_ONLY):
        *parents, leaf = dotted.split(".")
        d = out
        for p in parents:
            d = d[p]
        d.pop(leaf, None)
    return out


def stage_key(*parts: Any) -> str:
    """A short hash of ``parts`` (JSON, keys sorted)."""
    return hashlib.sha256(json.dumps(parts, sort_keys=True, default=str).encode()).hexdigest()[:16]


def store_key(cfg: Config) -> str:
    """The key of the store ``cfg`` collects: its content-deciding part."""
    return stage_key(keyed_identity(store_identity(cfg.to_dict())))


def detector_key(cfg: Config, init: str | None = None, extra: str | None = None) -> str:
    """The key of a pretrained detector: seed, detector and pretrain sections, store, inputs."""
    ident = identity(cfg)
    mixture = [store_key(w) for w in mixture_worlds(cfg)]  # what the other worlds hold
    return stage_key("detector", ident["seed"], ident["detector"], ident["pretrain"],
                     store_key(cfg), init, extra, *([mixture] if mixture else []))


def train_key(cfg: Config, method: str, detector_digest: str) -> str:
    """The key of a training run: the method, the config's identity, the detector weights."""
    return stage_key("train", method, identity(cfg), detector_digest)


def run_key(run: Path, method: str, finished: bool = True) -> str | None:
    """The key of a run directory; None if it is not finished (``finished``) or holds no
    checkpoint yet."""
    if not (run / ("test_metrics.json" if finished else "meta.json")).is_file():
        return None  # meta.json: written last, so a checkpoint without it is no whole one
    meta = read_meta(run)
    return train_key(read_config(run, meta), method, meta["detector_sha256"])


class Budget:
    """``stages.json``: per stage its key, how long it took, and whether this run redid it.
    Each save lays this process's records over the file as it is then, so stages run by hand
    in other processes beside a study keep theirs."""

    def __init__(self, out: Path) -> None:
        self.path = out / "stages.json"
        self.stages: dict[str, dict[str, Any]] = self.read()
        self.now: dict[str, str] = {}  # stage -> "ran" | "cached", this invocation
        self.mine: set[str] = set()  # the stages whose records this process wrote

    def read(self) -> dict[str, dict[str, Any]]:
        return read_json(self.path, STAGES_FIX) if self.path.is_file() else {}

    def run(self, name: str, key: str, done: Callable[[], bool], work: Callable[[], Any],
            past_seconds: Callable[[], float | None] = lambda: None, echo=print) -> None:
        """Skip ``work`` when ``done()``; else run it and record its time."""
        if done():
            self.refresh()  # another process may have recorded it since
            rec = self.stages.get(name, {})
            if rec.get("key") != key:  # made by an earlier command: adopt it
                self.record(name, {"key": key, "seconds": past_seconds(), "made": "before"})
            self.now[name] = "cached"
            echo(f"[cached] {name}")
            return
        echo(f"[run]    {name}")
        t0 = time.perf_counter()
        work()
        self.now[name] = "ran"
        self.record(name, {"key": key, "seconds": time.perf_counter() - t0,
                           "made": time.strftime("%Y-%m-%d %H:%M")})

    def record(self, name: str, rec: dict[str, Any]) -> None:
        """Write ``name``'s record into ``stages.json``, keeping the other processes' ones."""
        self.mine.add(name)
        self.stages[name] = rec
        self.refresh()
        write_json(self.path, self.stages)

    def refresh(self) -> None:
        """The records on disk, with this process's own laid over them."""
        self.stages = {**self.read(), **{n: self.stages[n] for n in self.mine}}


def log_seconds(run: Path) -> float | None:
    """Seconds a finished run's log says it took."""
    log = run / "log.jsonl"
    if not log.is_file():
        return None
    lines = read_log(log)
    return 60 * lines[-1]["minutes"] if lines and "minutes" in lines[-1] else None


def variant(cfg: Config, **sections: dict[str, Any]) -> Config:
    """``cfg`` with some fields of some sections replaced (``store`` as a plain value)."""
    changes: dict[str, Any] = {}
    for name, fields in sections.items():
        changes[name] = (fields if not isinstance(fields, dict)
                         else dataclasses.replace(getattr(cfg, name), **fields))
    return dataclasses.replace(cfg, **changes)


def fewer_tasks(cfg: Config, tasks: int) -> dict[str, int]:
    """The train section that trains on the first ``tasks`` training tasks for as many steps
    as the preset does on all of them: epochs, the evaluation cadence and the averaged last
    epochs scaled by the ratio of the task counts. (A task's index alone decides its scene and
    start pose, so a store with fewer tasks holds the first of the preset's.)"""
    f, t = cfg.collect.n_train_tasks / tasks, cfg.train
    return {"tasks": tasks, "epochs": max(1, round(t.epochs * f)),
            "eval_every": round(t.eval_every * f), "average_last": round(t.average_last * f)}


def scenes_variant(cfg: Config, name: str) -> Config:
    """The store of ``name`` (:data:`OTHER_SCENES`): twice the test split's tasks, in the next
    block of as many scenes after the test scenes (val: the first such block), nothing else."""
    k = OTHER_SCENES.index(name) + 1
    return variant(cfg, store=f"{cfg.store}_{name}",
                   sim={"n_train_scenes": cfg.sim.n_train_scenes + k * cfg.sim.n_test_scenes},
                   collect={"n_pretrain_frames": 0, "n_train_tasks": 0,
                            "n_test_tasks": 2 * cfg.collect.n_test_tasks})


def slug(row: str) -> str:
    """A file name for a table row."""
    return "".join(c if c.isalnum() else "-" for c in row).strip("-")


def write_json(path: Path, data: Any) -> None:
    """``data`` as sealed JSON, atomically."""
    atomic.write_bytes(path, sealed_json(data))


def keyed_json(path: Path, key: str) -> bool:
    return path.is_file() and read_json(path, EVAL_FIX).get("key") == key


def detector_inputs(init: Path | None, extra: str | None) -> tuple[str | None, str | None]:
    """What a detector starts from besides its config: the initial weights' digest and the
    content of the extra store of pretraining frames."""
    return (None if init is None else sha256(init / "model.safetensors"),
            None if extra is None else stage_key(keyed_identity(Store(extra).manifest["identity"])))


@dataclasses.dataclass(frozen=True)
class Main:
    """What the main stages made, which the ablations start from."""

    store: Store  # the preset's store
    digest: str  # the study's detector weights' digest
    runs: dict[tuple[str, int], Path]  # (method, seed) -> its run folder


class Ablation(Protocol):
    """One ablation of the study (a module of :mod:`interactron.ablations` each)."""

    name: str  # as ``--ablations`` names it (:data:`ABLATIONS`)
    table: str | None  # the report table its rows go in (None: a section of its own)
    seeded: bool  # run seed by seed after the main rows (else once, after those that are)

    def run(self, study: Study, main: Main, seeds: list[int]) -> None:
        """Train and evaluate what it needs at ``seeds`` through ``study``'s stages, adding
        its rows to the study's tables."""


class Study:
    """The stages of one preset, in order; ``run()`` does what is not done yet."""

    def __init__(self, preset: str, out: Path, seeds: int, ablations: tuple[str, ...],
                 overrides: list[str] | None = None, shipped: bool = True,
                 progress: bool = True, echo: Callable[[str], None] = print,
                 data: Path | None = None, frames: tuple[int, ...] | None = None,
                 frames_tasks: int | None = None, frames_seeds: int = 1, *,
                 registry: Mapping[str, Ablation]) -> None:
        """``registry``: every ablation by name (:data:`interactron.ablations.REGISTRY`), the
        chosen ones run in its order; ``data``: where the stores go (default: ``out``/data), as
        the preset's store name (``--set store=...`` overrides that); ``frames``,
        ``frames_tasks``, ``frames_seeds``: the frames ablation's trajectory lengths, training
        tasks (:data:`FRAMES`, :data:`FRAMES_TASKS`) and seeds (0..N-1, apart from ``seeds``:
        its deeper stores cost more a seed than the main rows)."""
        if preset not in PRESETS:
            raise ReproduceError(f"unknown preset '{preset}'; choose one of {', '.join(PRESETS)}")
        bad = sorted(set(ablations) - set(ABLATIONS))
        if bad:
            raise ReproduceError(f"unknown ablation {bad[0]!r}; choose from {', '.join(ABLATIONS)}")
        self.preset, self.out, self.seeds = preset, Path(out), list(range(seeds))
        self.data = data
        self.copied: set[str] = set()  # stages that copied a shipped checkpoint, not made it
        self.ablations, self.shipped, self.progress, self.echo = ablations, shipped, progress, echo
        self.plan = [a for name, a in registry.items() if name in ablations]
        det = self.out / "detector"
        store = Path(data if data is not None else self.out / "data") / Path(
            load_config(PRESETS[preset]).store).name
        self.cfg = load_config(PRESETS[preset], [f"store={store}", f"train.out={self.out}",
                                                 f"train.detector={det}",
                                                 f"pretrain.out={det}", *(overrides or [])])
        self.frames = tuple(frames or FRAMES[preset])
        self.frames_tasks = FRAMES_TASKS[preset] if frames_tasks is None else frames_tasks
        base = self.cfg.collect.depth + 1
        if any(n <= base for n in self.frames):
            raise ReproduceError(f"--frames {','.join(map(str, self.frames))}: each length must "
                                 f"exceed the preset's {base} frames, e.g. --frames {base + 2}")
        if self.frames_tasks < 0:
            raise ReproduceError(f"--frames-tasks {self.frames_tasks}: give a count >= 0 (0 = "
                                 "every training task)")
        self.frames_seeds = list(range(frames_seeds))
        if not self.frames_seeds:
            raise ReproduceError(f"--frames-seeds {frames_seeds}: give a count >= 1")
        if "frames" in self.ablations and not self.frames_fewer and frames_seeds > seeds:
            raise ReproduceError(f"--frames-seeds {frames_seeds} with every training task: the "
                                 f"preset's length is the main rows', so pass --seeds "
                                 f"{frames_seeds} or fewer --frames-tasks")
        self.budget = Budget(self.out)
        self.rows: dict[str, dict[str, list[dict[str, Any]]]] = {}  # table -> row -> seeds
        # split (test, val, holdout) -> row -> seeds' metrics with their detections
        self.scenes: dict[str, dict[str, list[dict[str, Any]]]] = {}
        self.scene_stores: dict[str, Store] = {}
        self.headrooms: dict[str, dict[str, Any]] = {}  # split -> ceilings (ablations.headroom)
        # Table 2's rows on the alt domain's test tasks, with their detections (ablations.transfer)
        self.transfer_scenes: dict[str, dict[str, list[dict[str, Any]]]] = {}
        self.transfer_store: Store | None = None
        # Table 4's rows on the test split's tasks, with their detections (ablations.frames)
        self.frames_scenes: dict[str, dict[str, list[dict[str, Any]]]] = {}

    def frames_flags(self) -> list[tuple[str, str]]:
        """The command's frames-ablation flags that differ from the preset's defaults."""
        if "frames" not in self.ablations:
            return []
        flags = []
        if self.frames != FRAMES[self.preset]:
            flags.append(("frames", ",".join(map(str, self.frames))))
        if self.frames_tasks != FRAMES_TASKS[self.preset]:
            flags.append(("frames-tasks", str(self.frames_tasks)))
        if len(self.frames_seeds) != 1:
            flags.append(("frames-seeds", str(len(self.frames_seeds))))
        return flags

    # --- helpers ---------------------------------------------------------------------------
    def stage(self, name: str, key: str, done: Callable[[], bool], work: Callable[[], Any],
              past: Callable[[], float | None] = lambda: None) -> None:
        self.budget.run(name, key, done, work, past, self.echo)
        if name in self.copied:  # kept with the stage's record: a rerun's report says so too
            self.budget.record(name, {**self.budget.stages[name], "copied": True})

    def add(self, table: str, row: str, metrics: dict[str, Any]) -> None:
        self.rows.setdefault(table, {}).setdefault(row, []).append(metrics)

    def collect(self, cfg: Config, name: str) -> Store:
        from interactron.data.collect import collect

        def done() -> bool:
            try:
                Store(cfg.store, expect=cfg.to_dict())
                return True
            except StoreError:
                return False

        def past() -> float | None:  # what the collection that made the store took
            return Store(cfg.store).manifest.get("collect_seconds_last_run")

        self.stage(name, store_key(cfg), done,
                   lambda: collect(cfg, cfg.store, progress=self.progress), past)
        return Store(cfg.store)

    def detector(self, cfg: Config, out: Path, name: str, init: Path | None = None,
                 extra: str | None = None) -> str:
        """Pretrain (or copy the shipped) detector into ``out``; returns its weights' digest."""
        from interactron.pretrain import pretrain

        inputs = detector_inputs(init, extra)
        key = detector_key(cfg, *inputs)

        def finished(d: Path) -> bool:
            if not (d / "model.safetensors").is_file():
                return False
            meta = read_meta(d)
            return (meta.get("step") == cfg.pretrain.iterations
                    and detector_key(read_config(d, meta), *inputs) == key)

        def work() -> None:
            shipped = SHIPPED / self.preset / "detector"
            if init is None and self.shipped and finished(shipped):
                out.mkdir(parents=True, exist_ok=True)
                for f in shipped.iterdir():
                    if f.is_file():
                        shutil.copy2(f, out / f.name)
                self.echo(f"         copied the shipped detector from {shipped}")
                self.copied.add(name)
                return
            pretrain(cfg, cfg.store, out, progress=self.progress, extra_store=extra, init=init)

        self.stage(name, key, lambda: finished(out), work, lambda: log_seconds(out))
        return sha256(out / "model.safetensors")

    def features(self, store: Store, name: str, splits: tuple[str, ...] = ("train", "test")
                 ) -> None:
        from interactron.checkpoint import load_detector
        from interactron.data.features import (
            build_cache,
            cache_identity,
            cache_is_fresh,
            find_cache,
        )

        det_dir = Path(self.cfg.train.detector)
        dtype = self.cfg.train.feature_dtype
        ident = cache_identity(det_dir, store, dtype)

        def done() -> bool:
            return all(cache_is_fresh(find_cache(det_dir, store, split, dtype), ident)
                       for split in splits)

        def work() -> None:
            detector = load_detector(det_dir)[0]
            for split in splits:
                build_cache(detector, det_dir, store, split, dtype, progress=self.progress)

        def past() -> float | None:  # what building the caches took (recorded since v0.1)
            metas = [find_cache(det_dir, store, split, dtype) / "meta.json" for split in splits]
            times = [read_json(m, CACHE_FIX).get("seconds") for m in metas]
            return None if None in times else sum(times)

        self.stage(name, stage_key("features", ident, splits), done, work, past)

    def train(self, cfg: Config, method: str, run: Path, name: str, detector_digest: str
              ) -> dict[str, Any]:
        """Train ``method`` into ``run`` on the study's detector (weights ``detector_digest``),
        or copy the shipped run where it is the same (seed 0's, with ``shipped``)."""
        from interactron.train import train

        key = train_key(cfg, method, detector_digest)
        if run_key(run, method, finished=False) not in (None, key):  # finished or not
            raise ReproduceError(f"{run} holds a run of another config; move it away or pass "
                                 "another --out (nothing was overwritten)")

        def work() -> None:
            shipped = SHIPPED / self.preset / method  # seed 0's run, shipped with the code
            if self.shipped and run_key(shipped, method, finished=False) == key:
                from interactron.checkpoint import export_checkpoint
                from interactron.evaluation import evaluate_checkpoint

                # the same weights, exported against the study's copy of the shipped detector
                export_checkpoint(shipped, run, base=Path(cfg.train.detector))
                write_json(run / "test_metrics.json",  # as train writes them, on this store
                           evaluate_checkpoint(run, cfg.store))
                self.echo(f"         copied the shipped run from {shipped}")
                self.copied.add(name)
                return
            train(cfg, method, run, progress=self.progress)

        self.stage(name, key, lambda: run_key(run, method) == key, work,
                   lambda: log_seconds(run))
        return read_json(run / "test_metrics.json", METRICS_FIX)

    def evaluation(self, name: str, path: Path, key: str, fn: Callable[[], dict[str, Any]]
                   ) -> dict[str, Any]:
        self.stage(name, key, lambda: keyed_json(path, key),
                   lambda: write_json(path, {"key": key, "metrics": fn()}))
        return read_json(path, EVAL_FIX)["metrics"]

    def evaluate(self, checkpoint: Path, store: Store, seed: int, as_method: str | None = None,
                 adapt: bool = True, other_scenes: bool = False, with_results: bool = False
                 ) -> dict[str, Any]:
        """Test metrics (from the cache of the checkpoint's detector) with the preset's
        test-time settings (see :func:`~interactron.evaluation.evaluate_checkpoint`)."""
        from interactron.evaluation import evaluate_checkpoint

        knobs: dict[str, dict[str, Any]] = {"adapt": {"at_test": adapt}}
        for dotted in BASELINE_STEPS:
            section, key = dotted.split(".")
            knobs.setdefault(section, {})[key] = value_at(self.cfg, dotted)
        return evaluate_checkpoint(checkpoint, store, seed, as_method, knobs,
                                   self.cfg.train.feature_dtype, self.progress,
                                   other_scenes, with_results)

    def other_scenes(self, store: Store) -> None:
        """The stores the rows are also scored on: the test split and :data:`OTHER_SCENES`,
        each collected (if missing) with its feature cache."""
        self.scene_stores = {"test": store}
        for name in OTHER_SCENES:
            sc = scenes_variant(self.cfg, name)
            self.scene_stores[name] = self.collect(sc, f"collect {name} scenes")
            self.features(self.scene_stores[name], f"feature caches, {name} scenes",
                          splits=("test",))

    def score(self, row: str, checkpoint: Path, ident: Any, seed: int,
              as_method: str | None = None, adapt: bool = True) -> None:
        """``row`` of seed ``seed`` scored on every split of :meth:`other_scenes`, keeping its
        detections for the paired-bootstrap intervals of the report."""
        for split, st in self.scene_stores.items():
            path = self.out / "evals" / "scenes" / split / slug(row) / f"seed{seed}.json"
            key = self.eval_key("scenes", row, ident, seed, stage_key(
                keyed_identity(st.manifest["identity"])))
            self.scenes.setdefault(split, {}).setdefault(row, []).append(self.evaluation(
                f"score {row} seed{seed}, {split} scenes", path, key,
                lambda st=st, split=split: self.evaluate(checkpoint, st, seed, as_method, adapt,
                                                         other_scenes=split != "test",
                                                         with_results=True)))

    def eval_key(self, *parts: Any) -> str:
        """The key of an evaluation: what it evaluates and the preset's test-time knobs."""
        return stage_key("eval", *parts, {LAYOUT_2_PLACE[d].split(".")[1]: value_at(self.cfg, d)
                                          for d in BASELINE_STEPS})  # keyed by layout-2 names

    # --- the study -------------------------------------------------------------------------
    def run(self) -> Path:
        """Every stage, in order, skipping the finished ones; returns the report's folder."""
        with exclusive(self.out, "study"):
            return self._run()

    def _run(self) -> Path:
        cfg, out = self.cfg, self.out
        self.echo(f"reproduce --preset {self.preset}: {len(self.seeds)} seed(s), ablations: "
                  f"{', '.join(self.ablations) or 'none'} -> {out}")
        store = self.collect(cfg, "collect")
        for world in mixture_worlds(cfg):  # the other worlds of a mixed pretraining
            self.collect(world, f"collect {Path(world.store).name}")
        det_dir = Path(cfg.train.detector)
        digest = self.detector(cfg, det_dir, "pretrain detector")
        self.features(store, "feature caches")
        self.other_scenes(store)
        self.add("main", "single-frame", self.evaluation(
            "evaluate single-frame", out / "evals" / "single-frame.json",
            self.eval_key("single-frame", digest, store_key(cfg)),
            lambda: self.evaluate(det_dir, store, cfg.seed)))
        self.score("single-frame", det_dir, digest, cfg.seed)
        runs: dict[tuple[str, int], Path] = {}
        for seed in self.seeds:
            cs = variant(cfg, seed=seed)
            for method in TRAINABLE:
                run = out / method / f"seed{seed}"
                self.add("main", method, self.train(cs, method, run,
                                                    f"train {method} seed{seed}", digest))
                runs[method, seed] = run
                self.score(method, run, run_key(run, method), seed)
        main = Main(store, digest, runs)
        for seed in self.seeds:  # the seeded ablations seed by seed, then the others once
            for ablation in (a for a in self.plan if a.seeded):
                ablation.run(self, main, [seed])
        for ablation in (a for a in self.plan if not a.seeded):
            ablation.run(self, main, self.seeds)
        self.echo("[run]    report")
        from interactron.report import write_study

        return write_study(self, out / "report", rollouts(self, out / "report"))

    @property
    def frames_fewer(self) -> int:
        """N where the frames ablation trains on the first N training tasks only (N below the
        preset's count), else 0 (all of them)."""
        n = self.frames_tasks
        return n if 0 < n < self.cfg.collect.n_train_tasks else 0

    def stage_table(self) -> list[dict[str, Any]]:
        """Budget rows: each stage of this study, cached or run now, and its minutes."""
        rows = []
        for name, status in self.budget.now.items():  # in the order this run met them
            rec = self.budget.stages[name]
            if rec.get("copied"):
                status += ", a copy of the shipped checkpoint"
            rows.append({"stage": name, "status": status, "made": rec.get("made"),
                         "minutes": None if rec.get("seconds") is None else rec["seconds"] / 60})
        return rows



def rollouts(study: Study, out: Path, episodes: int = 2) -> list[Path]:
    """Fig. 4-style pictures of live episodes (one a file) of ``study``'s Interactron at its first
    seed on the first test scenes, next to the study's detector alone."""
    from interactron.agent import episodes_sheet, run_episode
    from interactron.checkpoint import load_detector
    from interactron.methods import load_method
    from interactron.sim import make_simulator, scene_ids

    model = load_method(study.out / "interactron" / f"seed{study.seeds[0]}")
    frozen = load_detector(study.cfg.train.detector)[0]
    sim = make_simulator(model.cfg.sim)
    paths = []
    try:
        for k, scene in enumerate(scene_ids(model.cfg.sim, "test")[:episodes]):
            ep = run_episode(model, scene, model.cfg.seed, sim, frozen)
            paths.append(episodes_sheet([ep], model, 0.5, out / f"rollout_{k}.png",
                                        f"{model.name}, test scene {scene}: detections "
                                        ">= 0.5"))
    finally:
        sim.close()
    return paths
