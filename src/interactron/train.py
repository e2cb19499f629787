"""`interactron train`: meta-training of every trainable method, in the loop of
:func:`interactron.trainer.fit`.

A step takes a batch of training tasks, lets the method's policy choose each task's trajectory
in the stored action tree, reads those frames from the feature cache, asks the method to fill
the gradients (for Interactron: one meta-step of Algorithm 1), clips and applies them with Adam.
Batch order and trajectories are functions of (seed, step), and ``state.pt`` holds everything
else, so a killed run resumed with the same command ends with the same weights.

Under torchrun each process takes its contiguous slice of the (global) batch; the gradients are
summed over processes before clipping, so every process applies the update one process would.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import numpy as np
import torch

from interactron import atomic, distributed
from interactron.checkpoint import (
    CheckpointError,
    check_finished_weights,
    load_detector,
    relative_detector,
    require_finished,
)
from interactron.config import Config
from interactron.data.datasets import batch_indices
from interactron.data.features import ConcatCache, FeatureCache, build_cache
from interactron.data.store import PRETRAIN_ONLY, RUN_SEED, Store, StoreError
from interactron.data.tree import follow
from interactron.evaluation import evaluate_method
from interactron.frames import TaskFrames
from interactron.integrity import sealed_json, sha256
from interactron.methods import TRAINED, Method, build_method
from interactron.methods.base import Reduction
from interactron.models.detr.criterion import build_criterion
from interactron.models.detr.detector import Detector
from interactron.options.hook import TrainingSetup
from interactron.trainer import Processes, Run, TrainingError, check_run, fit, owned

TRAIN_STREAM = 7  # trajectory rng stream of training (evaluation uses its own)
# what a method's slice of the batch needs of the others: totals over the processes, and the
# cost-table updates of every process in rank order (the identity in one process)
ACROSS_PROCESSES = Reduction(total=distributed.total, gather=distributed.all_gather)
TORCHRUN = Processes(distributed.sum_gradients, distributed.any_rank)  # what the loop needs


def run_dir(cfg: Config, method: str) -> Path:
    """Where a run goes by default: {train.out}/{method}/seed{seed}."""
    return Path(cfg.train.out) / method / f"seed{cfg.seed}"


def lr_factor(step: int, total: int, warmup: int) -> float:
    """Linear warm-up, then linear annealing to zero (the paper's schedule)."""
    if step < warmup:
        return (step + 1) / warmup
    return max(0.0, 1 - (step - warmup) / max(1, total - warmup))


def trainable_state(method: Method) -> dict[str, torch.Tensor]:
    """The parameters training changes (θ and φ), by state-dict name."""
    return {n: p.detach().clone() for n, p in method.named_parameters() if p.requires_grad}


class WeightAverage:
    """Uniform running mean of the trainable weights, one sample per epoch end."""

    def __init__(self, state: dict[str, Any] | None = None) -> None:
        self.count = 0 if state is None else state["count"]
        self.mean: dict[str, torch.Tensor] = {} if state is None else state["mean"]

    def add(self, weights: dict[str, torch.Tensor]) -> None:
        """One more sample (float64 running mean)."""
        self.count += 1
        if self.count == 1:
            self.mean = {k: v.detach().clone().double() for k, v in weights.items()}
        else:
            for k, v in weights.items():
                self.mean[k] += (v.double() - self.mean[k]) / self.count

    def weights(self) -> dict[str, torch.Tensor]:
        """The mean, as float32 weights."""
        return {k: v.float() for k, v in self.mean.items()}

    def state(self) -> dict[str, Any]:
        """What ``state.pt`` keeps to resume the average."""
        return {"count": self.count, "mean": self.mean}


NOT_COMPARED = (*PRETRAIN_ONLY, *RUN_SEED)  # config keys a training run's store may differ in


def build_fresh(cfg: Config, name: str, detector: Detector, categories: int, frames: int,
                train_tasks: int) -> Method:
    """``name`` newly built around ``detector`` from the config's seed: where training starts."""
    torch.manual_seed(cfg.seed)
    return build_method(name, cfg, detector, build_criterion(cfg.detector, categories), frames,
                        train_tasks)


def open_store(cfg: Config) -> tuple[Detector, dict[str, Any], Store]:
    """The pretrained detector of ``train.detector``, its metadata and the config's store,
    refused where they do not belong together."""
    detector, det_cfg, meta = load_detector(cfg.train.detector)
    if det_cfg.detector != cfg.detector:
        raise CheckpointError(f"{cfg.train.detector} was pretrained with another detector "
                              "config; use its config (or point train.detector to a matching "
                              "checkpoint)")
    store = Store(cfg.store, expect=cfg.to_dict(), ignore=NOT_COMPARED)
    if store.categories != meta["categories"] or store.image_size != meta["image_size"]:
        raise CheckpointError(f"{cfg.train.detector} was trained on other categories or image "
                              f"size than store {store.root}")
    return detector, meta, store


def feature_caches(cfg: Config, detector: Detector, store: Store,
                   splits: tuple[str, ...] = ("train", "test"), progress: bool = True
                   ) -> dict[str, list[FeatureCache]]:
    """The detector's feature caches of ``splits``, built where missing or stale: for
    ``train`` one per store of :func:`training_stores`, for ``test`` the store's own."""
    stores = {"train": training_stores(cfg, store) if "train" in splits else [],
              "test": [store]}
    with distributed.main_first():  # rank 0 builds the shared cache, the others then read it
        return {split: [build_cache(detector, cfg.train.detector, s, split,
                                    cfg.train.feature_dtype, progress=progress)
                        for s in stores[split]] for split in splits}


def prepare(cfg: Config, name: str, progress: bool = True
            ) -> tuple[Method, Store, FeatureCache | ConcatCache, FeatureCache]:
    """The method around the pretrained detector, the store and both splits' feature caches."""
    detector, meta, store = open_store(cfg)
    if store.num_tasks("train") == 0:
        raise StoreError(f"store {store.root} has no training tasks; collect one with "
                         "collect.n_train_tasks > 0")
    check_batch_size(cfg, store)  # before the caches and the batches take any memory
    caches = feature_caches(cfg, detector, store, progress=progress)
    train_cache = caches["train"][0] if len(caches["train"]) == 1 else ConcatCache(
        caches["train"])
    method = build_fresh(cfg, name, detector, len(meta["categories"]), train_cache.depth + 1,
                         train_cache.num_tasks)
    return method, store, train_cache, caches["test"][0]


def _task_files(store: Store) -> set[str]:
    """The SHA-256 of each training task's file (the same task collected again: the same
    bytes; the manifest's timing fields do not enter)."""
    return {v for k, v in store.manifest["checksums"].items() if k.startswith("train/")}


def check_other_tasks(extra: Store, stores: list[Store]) -> None:
    """Refuse a store of ``train.extra_stores`` that holds training tasks one of ``stores``
    holds: they would count twice."""
    mine = _task_files(extra)
    for other in stores:
        shared = len(mine & _task_files(other))
        if shared:
            raise StoreError(f"store {extra.root} of train.extra_stores holds {shared} of the "
                             f"training tasks of store {other.root} (the same files): they "
                             "would count twice; list stores of other tasks only")


def training_stores(cfg: Config, store: Store) -> list[Store]:
    """``store`` and the stores of ``train.extra_stores``, whose training tasks follow its
    own: each must hold training tasks collected with the same settings and categories (its
    scenes, tasks and world seed may differ)."""
    stores, seen, digests = [store], {store.root.resolve()}, {store.digest: store.root}
    for path in cfg.train.extra_stores:
        extra = Store(path)
        if extra.root.resolve() in seen:
            raise StoreError(f"train.extra_stores names {path} twice, or the store itself; "
                             "list each other store once")
        if extra.digest in digests:
            raise StoreError(f"store {path} of train.extra_stores is a copy of store "
                             f"{digests[extra.digest]} (the same content digest): its tasks "
                             "would count twice; list stores of other tasks only")
        check_other_tasks(extra, stores)
        seen.add(extra.root.resolve())
        digests[extra.digest] = extra.root
        extra.check_compatible(cfg.to_dict(), "this", other_world=True)
        if extra.categories != store.categories or extra.num_tasks("train") == 0:
            raise StoreError(f"store {path} has no training tasks or other categories than "
                             f"{store.root}; train.extra_stores takes stores of more training "
                             "tasks collected with the same settings (e.g. configs/cpu_more.yaml)")
        stores.append(extra)
    return stores


def training_pool(store: Store, scenes: int, tasks: int = 0) -> list[int]:
    """The training tasks a run draws its batches from: all, or only the store's first
    ``tasks`` (``train.tasks`` > 0), and of those only the ones of the first ``scenes``
    training scenes (``train.scenes`` > 0)."""
    n = store.num_tasks("train")
    if tasks > n:
        raise StoreError(f"store {store.root} has {n} training tasks, fewer than train.tasks="
                         f"{tasks}; lower train.tasks (0 = every task)")
    first = range(tasks or n)
    if scenes == 0:
        return list(first)
    pool = [i for i in first if int(store.task("train", i).attrs["scene"]) < scenes]
    if not pool:
        raise StoreError(f"store {store.root} has no training task in its first {scenes} "
                         "scenes; raise train.scenes (0 = every scene)")
    return pool


def check_batch_size(cfg: Config, store: Store) -> None:
    """Refuse a ``train.batch_size`` larger than the training tasks a run draws from (every
    batch would hold tasks twice, and its memory grows with the batch)."""
    t = cfg.train
    n = (len(training_pool(store, t.scenes, t.tasks)) if not t.extra_stores
         else sum(s.num_tasks("train") for s in training_stores(cfg, store)))
    if t.batch_size > n:
        raise TrainingError(f"train.batch_size {t.batch_size} is larger than the {n} training "
                            f"tasks the run draws from (store {store.root}"
                            f"{' and train.extra_stores' if t.extra_stores else ''}); lower "
                            f"train.batch_size to {n} or less")


def batch_frames(method: Method, cache: FeatureCache, tasks: list[int], epochs: list[int],
                 rngs: list[np.random.Generator]) -> TaskFrames:
    """The frames of a training batch: each task's trajectory (the method's exploration
    schedule, or else its policy) read from the cache, with tasks and actions attached."""
    states, actions, extra = [], [], []
    for k, epoch, rng in zip(tasks, epochs, rngs, strict=True):
        planned = method.training_actions(k, epoch, cache.depth, rng)
        if planned is None:
            states.append(method.rollout(cache, k, rng))
        else:
            states.append(follow(cache.tree(k), planned[0]))
            actions.append(planned[0])
            extra += [(k, a) for a in planned[1:]]
    frames = cache.gather(tasks, states)
    frames.tasks, frames.actions = list(tasks), actions or None
    if extra:
        explored = cache.gather([k for k, _ in extra], [follow(cache.tree(k), a)
                                                         for k, a in extra])
        explored.tasks, explored.actions = [k for k, _ in extra], [a for _, a in extra]
        frames.explored = explored
    return frames


def train(cfg: Config, name: str, out: str | Path | None = None,
          max_minutes: float | None = None, max_steps: int | None = None,
          progress: bool = True, device: str = "cpu", proceed: bool = False) -> dict[str, Any]:
    """Train (or resume) ``name`` on ``device`` (cpu or cuda); returns the final test metrics
    of the averaged weights (on rank 0; other torchrun ranks return {}). A finished run
    returns its metrics untouched; a run of another config is refused unless ``proceed``
    (``--continue``: an unfinished run goes on under the new config, the change logged). One
    process at a time trains into a run directory."""
    if name not in TRAINED:
        raise ValueError(f"method '{name}' has nothing to train; trainable: "
                         f"{', '.join(TRAINED)}")
    created = distributed.init(device)
    try:
        out = Path(out) if out is not None else run_dir(cfg, name)
        with owned(out, distributed.layout().main):  # only rank 0 writes
            return _train(cfg, name, out, max_minutes, max_steps, progress, device, proceed)
    finally:
        distributed.close(created)


def check_start(cfg: Config, name: str, out: Path, proceed: bool) -> dict[str, Any] | None:
    """Refuse a run that cannot start or go on in ``out`` (too few tasks a step for the
    processes, another method, config or detector); the final metrics of a run that finished
    there before with this config, None where training has to run."""
    t, world = cfg.train, distributed.layout().world
    if t.batch_size < world:
        raise TrainingError(f"train.batch_size {t.batch_size} is smaller than the {world} "
                            "processes; raise it or start fewer processes")
    require_finished(t.detector, what=None)  # a method trained on it must match it later
    held, final = check_run(out, cfg, name, proceed)
    weights = Path(t.detector) / "model.safetensors"
    if held is not None and weights.is_file() and held.get("detector_sha256") not in (
            None, sha256(weights)):
        raise CheckpointError(f"{out} was trained on another detector than {t.detector} (its "
                              "weights differ); point train.detector to that one, or train "
                              "into another --out")
    if final is not None:
        Store(cfg.store, cfg.to_dict(), NOT_COMPARED)  # a store that does not fit says so
        check_finished_weights(out)  # the metrics reported are those of whole weights
    return final


def prepare_hooks(cfg: Config, method: Method, store: Store,
                  cache: FeatureCache | ConcatCache, progress: bool) -> None:
    """Before a fresh run's first step, every hook of the method's options
    (``method.hooks``; none for a method without) does its own preparation."""
    hooks = getattr(method, "hooks", ())
    if not hooks:
        return
    setup = TrainingSetup(stores=training_stores(cfg, store),
                          caches=list(getattr(cache, "parts", [cache])),  # one a store
                          detector=method.detector,
                          cost_table=getattr(method, "cost_table", None), progress=progress)
    for hook in hooks:
        hook.prepare(setup)


def run_meta(cfg: Config, name: str, out: Path, store: Store, cache: FeatureCache | ConcatCache,
             tasks: int, total: int) -> dict[str, Any]:
    """What ``meta.json`` says of a training run besides its step and time."""
    return {"method": name, "frames": cache.depth + 1, "train_tasks": cache.num_tasks,
            "tasks_trained_on": tasks, "categories": store.categories,
            "image_size": store.image_size, "detector": cfg.train.detector,
            "detector_relative": relative_detector(out, cfg.train.detector),
            "detector_sha256": sha256(Path(cfg.train.detector) / "model.safetensors"),
            "total_steps": total}


def _train(cfg: Config, name: str, out: Path, max_minutes: float | None,
           max_steps: int | None, progress: bool, device: str, proceed: bool
           ) -> dict[str, Any]:
    t, lay = cfg.train, distributed.layout()
    torch.set_num_threads(t.threads)
    dev = distributed.device_for(device, lay)
    final = check_start(cfg, name, out, proceed)
    if final is not None:  # finished before, with this config: nothing to do
        return final if lay.main else {}
    method, store, train_cache, test_cache = prepare(cfg, name, progress and lay.main)
    if not (out / "state.pt").is_file():  # a resumed run's state holds what they filled
        prepare_hooks(cfg, method, store, train_cache, progress and lay.main)
    method.to(dev).train()
    opt = torch.optim.Adam(method.param_groups())
    pool = (training_pool(store, t.scenes, t.tasks) if not t.extra_stores  # the config
            else list(range(train_cache.num_tasks)))  # refuses scenes / tasks with extras
    total = math.ceil(t.epochs * len(pool) / t.batch_size)  # batches run on across epochs
    meta = run_meta(cfg, name, out, store, train_cache, len(pool), total)
    run = Run(out, method, opt, cfg, meta, total, f"train {name}", progress, lay.main, name, dev,
              proceed)
    stage = Training(run, method, pool, train_cache, test_cache, store, dev)
    return stage.finish() if fit(run, stage, TORCHRUN, max_minutes, max_steps) else stage.stop()


class Training:
    """Meta-training as :func:`~interactron.trainer.fit` runs it: batches of (seed, step), the
    method's backward pass, and after each step the weight average of the last epochs, the
    log, checkpoints and the test curve; then the final evaluation."""

    remedy = "lower adapt.alpha or the learning rates"

    def __init__(self, run: Run, method: Method, pool: list[int],
                 cache: FeatureCache | ConcatCache, test_cache: FeatureCache, store: Store,
                 device: torch.device) -> None:
        self.run, self.method, self.pool, self.cache = run, method, pool, cache
        self.test_cache, self.store, self.device = test_cache, store, device
        self.layout = distributed.layout()
        self.cfg, t = run.cfg, run.cfg.train
        self.grad_clip, self.max_bad_steps = t.grad_clip, t.max_bad_steps
        self.clip_groups = {g["name"]: g["params"] for g in run.opt.param_groups}
        self.average = WeightAverage(run.state.get("average"))  # of the last epochs' weights
        self.average_from = max(0, t.epochs - t.average_last)

    def epoch_at(self, step: int) -> int:
        """Completed epochs after ``step`` steps."""
        return min(self.cfg.train.epochs, step * self.cfg.train.batch_size // len(self.pool))

    @property
    def steps_per_epoch(self) -> float:
        """Steps an epoch (batches run on across epoch boundaries)."""
        return len(self.pool) / self.cfg.train.batch_size

    def lr_factor(self, step: int) -> float:
        """The paper's schedule (:func:`lr_factor`)."""
        return lr_factor(step, self.run.total, self.cfg.train.warmup)

    def batch(self, step: int) -> TaskFrames:
        """The tasks of (seed, step), this process's slice of them, each task's trajectory."""
        seed, b, n = self.cfg.seed, self.cfg.train.batch_size, len(self.pool)
        tasks = [self.pool[j] for j in batch_indices(step, b, n, seed)]
        epochs = [(step * b + j) // n for j in range(b)]  # each task's own visit count
        rngs = [np.random.default_rng([seed, TRAIN_STREAM, step, k]) for k in tasks]
        mine = distributed.local_slice(range(b), self.layout)
        with torch.no_grad():
            frames = batch_frames(self.method, self.cache, [tasks[j] for j in mine],
                                  [epochs[j] for j in mine], [rngs[j] for j in mine])
        return frames.to(self.device)

    def backward(self, frames: TaskFrames, step: int) -> dict[str, Any]:
        """The method fills the gradients (Algorithm 1 for Interactron): this process's share
        of the batch's."""
        return self.method.backward(frames, np.random.default_rng([self.cfg.seed, step]),
                                    ACROSS_PROCESSES, step)

    def after_step(self, step: int, logs: dict[str, Any], norms: dict[str, float]) -> None:
        """The weight average at the end of each of the last epochs, the log, checkpoints and
        the test curve."""
        t, run = self.cfg.train, self.run
        epoch = self.epoch_at(step)
        ended = epoch > self.epoch_at(step - 1)
        if ended and epoch > self.average_from:
            self.average.add(trainable_state(self.method))
        if step % t.log_every == 0 or step == 1:
            run.bar.set_postfix(loss=f"{logs['loss']:.3f}")
            run.record({"step": step, "epoch": step / self.steps_per_epoch,
                        "minutes": run.minutes(), **logs,
                        **{f"grad_norm_{k}": v for k, v in norms.items()},
                        "skipped": run.skipped, "lr": run.opt.param_groups[0]["lr"]})
        if step % t.checkpoint_every == 0:
            self.checkpoint()
        if (run.writes and t.eval_every and ended and epoch % t.eval_every == 0
                and step < run.total):
            self.test_metrics()  # logged for the curve, never used to select weights

    def checkpoint(self, final: bool = False) -> None:
        """The run's checkpoint, with the weight average's state."""
        self.run.checkpoint({"averaged_epochs": self.average.count if final else 0,
                             "finished": final}, {"average": self.average.state()})

    def test_metrics(self, **extra: Any) -> dict[str, Any]:
        """The method's test metrics, logged."""
        m = evaluate_method(self.method, self.test_cache, self.store, "test", self.cfg.seed)
        self.run.record({"step": self.run.step, "epoch": self.run.step / self.steps_per_epoch,
                         "minutes": self.run.minutes(), **extra,
                         **{f"test_{k}": v for k, v in m.items() if k != "per_class"}})
        return m

    def stop(self) -> dict[str, Any]:
        """A run stopped by its time or step limit: checkpointed, to resume."""
        self.checkpoint()
        self.run.close(curve=False)
        distributed.barrier()
        return {"stopped_at_step": self.run.step}

    def finish(self) -> dict[str, Any]:
        """The end of a run: the final weights are the uniform average of the last epochs',
        evaluated on the test tasks (on rank 0; the other processes return {})."""
        if self.average.count:
            self.method.load_state_dict({**self.method.state_dict(), **self.average.weights()})
        if not self.run.writes:
            distributed.barrier()  # wait for rank 0's evaluation and checkpoint
            return {}
        metrics = self.test_metrics(averaged_epochs=self.average.count)
        self.checkpoint(final=True)
        atomic.write_bytes(self.run.out / "test_metrics.json", sealed_json(metrics))
        self.run.close()
        distributed.barrier()
        return metrics
