"""The `interactron` command line: each subcommand parses, loads the config, calls one function."""

from __future__ import annotations

import contextlib
import sys
from collections.abc import Iterator
from pathlib import Path
from typing import Annotated

import rich.columns
import typer
import typer.rich_utils
from rich.table import Table

from interactron.config import load_config


class _FoldingTable(Table):
    """Typer's help tables, whose cells fold a word too long for its column onto the next
    line instead of cutting it with "…" (an 80-column pipe cut paths and method names)."""

    def add_row(self, *renderables, **kwargs) -> None:  # type: ignore[no-untyped-def]
        super().add_row(*renderables, **kwargs)
        for column in self.columns:
            column.overflow = "fold"


# typer lays out each option's help as rich Columns inside its options table: both fold
typer.rich_utils.Table = rich.columns.Table = _FoldingTable  # type: ignore[misc]

app = typer.Typer(
    add_completion=False, no_args_is_help=True, pretty_exceptions_enable=False,
    rich_markup_mode="markdown",
    help="Embodied adaptive object detection (Interactron) on an embedded simulator.")

ConfigOpt = Annotated[Path | None, typer.Option(
    "--config", "-c", help="YAML config (see configs/); defaults to the built-in CPU preset.")]
def _set(example: str) -> typer.models.OptionInfo:
    return typer.Option("--set", help=f"Override one config value, e.g. --set {example} "
                        "(repeatable; any section.key of the config).")


def _print_version(value: bool) -> None:
    if value:
        from importlib.metadata import version

        typer.echo(f"interactron {version('interactron')}")
        raise typer.Exit()


@app.callback()
def _options(version: Annotated[bool, typer.Option(
        "--version", callback=_print_version, is_eager=True,
        help="Print interactron's version and exit.")] = False) -> None:
    """Embodied adaptive object detection (Interactron) on an embedded simulator."""


CollectSet = Annotated[list[str] | None, _set("collect.n_test_tasks=20")]
PretrainSet = Annotated[list[str] | None, _set("pretrain.iterations=1000")]
TrainSet = Annotated[list[str] | None, _set("train.epochs=2")]
StudySet = Annotated[list[str] | None, _set("train.epochs=2")]


def _fail(message: str) -> None:
    if "tqdm" in sys.modules:  # a progress bar an error cut short ends its line first
        for bar in list(getattr(sys.modules["tqdm"].tqdm, "_instances", ())):
            bar.close()
    typer.secho(f"error: {message}", fg=typer.colors.RED, err=True)
    raise typer.Exit(2)


# the errors that mean bad input or a damaged file: each is one line that names the fix
USER_ERRORS = {
    "interactron.config": ("ConfigError",), "interactron.integrity": ("DamagedFile",),
    "interactron.locks": ("LockError",), "interactron.data.store": ("StoreError",),
    "interactron.data.collect": ("CollectionError",), "interactron.sim.base": (
        "SimulatorUnavailable",), "interactron.checkpoint": ("CheckpointError",),
    "interactron.distributed": ("DeviceError",), "interactron.train": ("TrainingError",),
    "interactron.report": ("ReportError",), "interactron.reproduce": ("ReproduceError",),
    "interactron.verify": ("OutputError",), "interactron.weights_import": ("WeightsError",),
    "interactron.coco": ("ScoreError",)}


def _user_errors() -> tuple[type[BaseException], ...]:
    """The classes of :data:`USER_ERRORS` of the modules loaded so far (an error of a module
    never imported cannot have been raised), without importing anything."""
    return tuple(getattr(sys.modules[m], name) for m, names in USER_ERRORS.items()
                 if m in sys.modules for name in names)


@contextlib.contextmanager
def _errors(where: Path | None = None) -> Iterator[None]:
    """Bad input, a damaged file and a failed write or read (under ``where``) end the command
    with one line and exit code 2, never a traceback."""
    try:
        yield
    except typer.Exit:
        raise
    except OSError as exc:
        _fail(_os_message(exc, where or Path(exc.filename or ".")))
    except Exception as exc:
        if isinstance(exc, _user_errors()):
            _fail(str(exc))
        raise


def _os_message(exc: OSError, where: Path) -> str:
    """One line for a failed write or read: what failed, where, and what to do."""
    import errno

    what = exc.strerror or str(exc)
    path = exc.filename or where
    if exc.errno in (errno.ENOSPC, errno.EFBIG, errno.EDQUOT):
        place = Path(path).absolute()  # a file outside ``where`` (a feature cache): its folder
        room = where if where.absolute() in (place, *place.parents) else Path(path).parent
        return (f"cannot write {path}: {what}; free disk space (or raise the file-size limit) "
                f"under {room} and rerun the same command: finished work is kept")
    if exc.errno in (errno.EACCES, errno.EPERM) and _an_input(Path(path), where):
        return (f"cannot read {path} ({what}); make it readable (chmod), or pass one that "
                "is")
    if exc.errno in (errno.ENOTDIR, errno.EEXIST, errno.EACCES, errno.EROFS, errno.EPERM):
        return (f"cannot write to {where} ({path}: {what}); choose an output directory that "
                "can be created and written")
    if exc.errno == errno.ENAMETOOLONG:
        return (f"cannot write {where}: its name is too long for the file system (with the "
                "hidden temporary written beside it); choose a shorter name")
    return f"{path}: {what}"


def _an_input(path: Path, where: Path) -> bool:
    """Whether a path that could not be opened is something a command reads: it exists
    outside its output ``where`` (what a command writes is a new temporary or folder)."""
    place = path.absolute()
    return place.exists() and where.absolute() not in (place, *place.parents)


def _folder_bytes(path: Path) -> int:
    """The bytes of the files directly in ``path`` (a cache split, an exported checkpoint)."""
    return sum(f.stat().st_size for f in path.iterdir() if f.is_file())


def _png(path: Path) -> Path:
    """``path``, refused unless it names a PNG (checked before any work)."""
    if path.suffix.lower() != ".png":
        _fail(f"--out {path} is no PNG file name; give one that ends in .png")
    return path


def _load(config: Path | None, overrides: list[str] | None):
    with _errors():
        return load_config(config, overrides)


TEST_ONLY = ("collect.n_pretrain_frames", "collect.n_train_tasks")  # what --test-only zeroes


@app.command()
def collect(
    config: ConfigOpt = None,
    out: Annotated[Path | None, typer.Option(
        help="Store directory (default: the config's `store`).")] = None,
    workers: Annotated[int | None, typer.Option(
        help="Worker processes (default: collect.workers; 0 = in this process).", min=0,
        max=1024)] = None,
    shard: Annotated[str | None, typer.Option(
        help="I/N: render only the units with index % N == I into --out; merge the N shard "
             "directories with `interactron merge-stores`.")] = None,
    test_only: Annotated[bool, typer.Option(
        "--test-only", help="Only the test tasks (no pretraining frames, no training tasks): "
                            "all `evaluate` and `report` need to score a checkpoint, e.g. a "
                            "shipped one (1.5 min for the CPU preset on 2 cores); default --out: "
                            "the config's store + '-test', e.g. data/cpu-test.")] = False,
    overrides: CollectSet = None,
) -> None:
    """Render pretraining frames and tasks (start pose + full action tree) into a store.

    Resumable: rerun the same command after an interruption and it continues where it stopped.
    A unit file that is damaged or missing (also in a complete store) is rendered again.

    A store of another config is refused, never overwritten; so is a second collection into a
    store that one is writing.
    """
    from interactron.data.collect import collect as run_collect
    from interactron.data.shards import parse_shard
    from interactron.verify import check_output

    if test_only:
        taken = [o for o in overrides or [] if o.split("=")[0].strip() in TEST_ONLY]
        if taken:
            _fail(f"--test-only sets {' and '.join(TEST_ONLY)} to 0; drop --set {taken[0]}")
        overrides = [*(overrides or []), *(f"{key}=0" for key in TEST_ONLY)]
    cfg = _load(config, overrides)
    root = out or Path(f"{cfg.store}-test" if test_only else cfg.store)
    with _errors(root):
        check_output(root, "collect", "store")
        part = parse_shard(shard) if shard is not None else None
        if part is not None and out is None:
            _fail("--shard needs its own --out directory (one per shard)")
        manifest = run_collect(cfg, root, workers, shard=part)
    if part is not None:
        typer.echo(f"shard {shard} in {root}: {len(manifest['checksums'])} unit files; merge "
                   "all shards with `interactron merge-stores OUT SHARD_DIR...`")
        return
    c = manifest["counts"]
    typer.echo(f"store {root}: {c['pretrain_frames']} pretraining frames, "
               f"{c['train_tasks']} train / {c['test_tasks']} test tasks "
               f"({c['train_frames'] + c['test_frames']} tree frames), "
               f"{manifest['bytes'] / 1e6:.1f} MB")


@app.command("merge-stores")
def merge_stores(
    out: Annotated[Path, typer.Argument(help="The store to write.")],
    shards: Annotated[list[Path], typer.Argument(
        help="Every shard directory of one collection (`collect --shard I/N --out DIR`).")],
) -> None:
    """Merge the N complete shards of a collection into one store.

    The store is the one a single collection would have written; shards of different configs
    (or a missing shard) are refused.
    """
    from interactron.data.shards import merge_stores as run_merge
    from interactron.verify import check_output

    with _errors(out):
        check_output(out, "merge-stores", "store",
                     {f"SHARD_DIR {i + 1}": s for i, s in enumerate(shards)}, flag="OUT")
        manifest = run_merge(out, shards)
    c = manifest["counts"]
    typer.echo(f"store {out}: {c['pretrain_frames']} pretraining frames, {c['train_tasks']} "
               f"train / {c['test_tasks']} test tasks from {len(shards)} shards")


@app.command("import-release")
def import_release(
    release: Annotated[Path, typer.Argument(
        metavar="DIR",
        help="The folder the authors' data.tar.gz unpacks to: annotations/, train/, test/.")],
    out: Annotated[Path, typer.Option(help="The store to write (new, or an empty folder).")],
    config: ConfigOpt = None,
    vocabulary: Annotated[Path | None, typer.Option(
        help="JSON list of the release's category names, index = category_id (default: "
             "generic names category_0000 ... category_1234).")] = None,
    pretrain_frames: Annotated[str, typer.Option(
        help="The pretraining split: roots (each training task's start frame), states "
             "(every state of the training trees) or none.")] = "roots",
    overrides: Annotated[list[str] | None, _set("sim.image_size=300")] = None,
) -> None:
    """Turn the authors' released data (allenai/interactron) into a store.

    Trees, actions, splits and categories map onto the store's own fields (docs/release.md);
    frames are resized where sim.image_size is not their 300 px. The store holds its config,
    STORE/config.yaml: pass it with -c to pretrain, cache, train and evaluate. Example:

    `interactron import-release data/interactron --out data/release -c configs/thor.yaml`

    `interactron pretrain -c data/release/config.yaml`

    `interactron train -c data/release/config.yaml --method interactron`
    """
    from interactron.data.release import CONFIG_FILE
    from interactron.data.release import import_release as run_import
    from interactron.verify import check_output

    cfg = _load(config, overrides)
    with _errors(out):
        check_output(out, "import-release", "store", {"DIR": release})
        manifest = run_import(release, out, cfg, vocabulary, pretrain_frames)
    c, info = manifest["counts"], manifest["release"]
    sizes = ", ".join(f"{w}x{h}" for w, h in info["source_image_sizes"])
    typer.echo(f"store {out}: {c['train_tasks']} train / {c['test_tasks']} test tasks "
               f"({c['train_frames'] + c['test_frames']} tree frames), {c['pretrain_frames']} "
               f"pretraining frames, {len(info['evaluated_categories'])} evaluated of "
               f"{len(manifest['categories'])} categories, {manifest['bytes'] / 1e6:.1f} MB")
    if info["resized"]:
        typer.echo(f"frames resized from {sizes} to {cfg.sim.image_size} px (sim.image_size)")
    typer.echo(f"its config: {out / CONFIG_FILE} (pass it with -c)")


@app.command()
def show(
    store: Annotated[Path, typer.Argument(help="Store directory made by `interactron collect`.")],
    split: Annotated[str, typer.Option(help="pretrain, train or test.")] = "test",
    index: Annotated[int, typer.Option(
        help="Task index (train/test) or first frame (pretrain).")] = 0,
    trajectory: Annotated[str | None, typer.Option(
        help="Actions to follow from the start, e.g. 0,2,2,1 "
             "(0 MoveAhead, 1 MoveBack, 2 RotateLeft, 3 RotateRight); default: the first "
             "states of the tree in breadth-first order.")] = None,
    max_frames: Annotated[int, typer.Option(help="At most this many frames on the sheet.",
                                            min=1)] = 20,
    columns: Annotated[int, typer.Option(help="Frames per row.", min=1)] = 5,
    out: Annotated[Path | None, typer.Option(
        help="PNG to write (default: runs/show/STORE_SPLIT_INDEX.png, with --trajectory "
             "runs/show/STORE_SPLIT_INDEX_t0-2-2-1.png).")] = None,
) -> None:
    """Draw a task's frames (or pretraining frames) with ground-truth boxes on a PNG sheet.

    Along a --trajectory, a move that left the agent in place (into a wall or furniture) is
    marked '(blocked)'.
    """
    from interactron.data.store import Store
    from interactron.sim.base import ACTION_NAMES
    from interactron.verify import check_output
    from interactron.viz import contact_sheet, draw_truth, save_png

    if split not in ("pretrain", "train", "test"):
        _fail(f"--split is '{split}'; choose pretrain, train or test")
    walk = f"_t{'-'.join(trajectory.replace(' ', '').split(','))}" if trajectory else ""
    path = _png(out or Path("runs") / "show" / f"{store.name}_{split}_{index}{walk}.png")
    with _errors(path):  # a damaged unit file says so in one line
        check_output(path, "show", inputs={"STORE": store})
        st = Store(store)
        tiles = []
        if split == "pretrain":
            frames = st.pretrain_index()
            if not 0 <= index < len(frames):
                _fail(f"--index {index} is out of range: the store has {len(frames)} pretraining "
                      "frames")
            for k in range(index, min(len(frames), index + max_frames)):
                shard, row = frames[k]
                fr = st.file("pretrain", shard).frame(row)
                tiles.append(draw_truth(fr.rgb, fr.boxes, fr.categories, st.categories,
                                        f"frame {k}"))
            title = f"{store.name}: pretraining frames {index}..{index + len(tiles) - 1}"
        else:
            if not 0 <= index < st.num_tasks(split):
                _fail(f"--index {index} is out of range: split {split} has "
                      f"{st.num_tasks(split)} tasks")
            task = st.task(split, index)
            if trajectory:
                try:
                    actions = [int(a) for a in trajectory.split(",")]
                    if any(a not in range(len(ACTION_NAMES)) for a in actions):
                        raise ValueError("actions are 0 to 3 (0 MoveAhead, 1 MoveBack, "
                                         "2 RotateLeft, 3 RotateRight)")
                    states = task.follow(actions)
                except ValueError as exc:
                    _fail(f"--trajectory {trajectory}: {exc}")
                names = ["start", *(ACTION_NAMES[a] + ("" if task.success[s, a] else
                                                        " (blocked)")
                                    for s, a in zip(states[:-1], actions, strict=True))]
            else:
                states = list(range(min(task.num_states, max_frames)))
                names = [f"d{task.depth[s]}" for s in states]
            for s, name in zip(states[:max_frames], names, strict=False):
                fr = task.frame(s)
                x, y, yaw = task.poses[s]
                tiles.append(draw_truth(fr.rgb, fr.boxes, fr.categories, st.categories,
                                        f"s{s} {name} ({x:.2f},{y:.2f},{yaw:.0f})"))
            title = (f"{store.name}: {split} task {index} (scene {task.attrs['scene']}, "
                     f"{task.num_states} states)")
        save_png(contact_sheet(tiles, min(columns, len(tiles)), title), path)
    if split != "pretrain" and trajectory:
        typer.echo(f"trajectory: {', '.join(names[1:])}")
    typer.echo(f"wrote {path}")


@app.command()
def pretrain(
    config: ConfigOpt = None,
    store: Annotated[Path | None, typer.Option(help="Store (default: the config's).")] = None,
    out: Annotated[Path | None, typer.Option(
        help="Run directory (default: pretrain.out); an existing run is resumed.")] = None,
    max_minutes: Annotated[float | None, typer.Option(
        help="Stop (with a checkpoint) after this many minutes of training.", min=0)] = None,
    proceed: Annotated[bool, typer.Option(
        "--continue", help="Go on with an unfinished run under a changed config (refused "
                           "otherwise); the change is logged.")] = False,
    overrides: PretrainSet = None,
) -> None:
    """Train the DETR detector on the store's pretraining frames (resumes a killed run).

    A finished run is left as it is (its metrics are printed); one process at a time trains
    into a directory.
    """
    from interactron.pretrain import pretrain as run_pretrain
    from interactron.verify import check_output

    cfg = _load(config, overrides)
    run = out or Path(cfg.pretrain.out)
    done = _finished_before(run)
    with _errors(run):
        check_output(run, "pretrain", "run", {"--store": store or cfg.store},
                     flag="--out" if out is not None else "pretrain.out")
        metrics = run_pretrain(cfg, store, out, max_minutes, proceed=proceed)
    if "stopped_at_step" in metrics:
        typer.echo(f"stopped at step {metrics['stopped_at_step']}; rerun the same command "
                   "to continue")
    elif metrics:
        if done:
            typer.echo("already finished: nothing trained; its final evaluation:")
        _print_metrics("single-frame (test, frame 0)", metrics)


def _finished_before(run: Path) -> bool:
    """Whether ``run`` already holds a finished run, whose rerun trains nothing: its final
    evaluation is written last, once training has finished (read from the file alone, so a
    damaged meta.json that the rerun repairs from the training state says the same)."""
    return (run / "test_metrics.json").is_file()


def _print_metrics(title: str, metrics: dict) -> None:
    from rich.console import Console
    from rich.table import Table

    from interactron.coco import METRICS, MINUS_ONE

    table = Table(title=title, caption=MINUS_ONE if any(metrics[k] == -1 for k in METRICS)
                  else None)
    for k in METRICS:
        table.add_column(k, justify="right")
    table.add_row(*(f"{metrics[k]:.3f}" for k in METRICS))
    Console().print(table)
    _print_pooled(metrics)


def _print_pooled(metrics: dict) -> None:
    """The authors' evaluator's pooled AP beside COCO's, where the metrics hold it."""
    from rich.console import Console
    from rich.table import Table

    from interactron.pooled_metric import POOLED_METRICS

    shown = [k for k in POOLED_METRICS if k in metrics]
    if not shown:
        return
    table = Table(title="the authors' pooled AP (not COCO's)",
                  caption="one curve over all classes: interactron.pooled_metric")
    for k in shown:
        table.add_column(POOLED_METRICS[k], justify="right")
    table.add_row(*(f"{metrics[k]:.3f}" for k in shown))
    Console().print(table)


def _print_per_class(per_class: dict[str, float]) -> None:
    from rich.console import Console
    from rich.table import Table

    table = Table(title="AP per class (nan: no ground truth)")
    names = list(per_class)
    half = -(-len(names) // 2)
    for _ in range(2):
        table.add_column("class")
        table.add_column("AP", justify="right")
    for k in range(half):
        row = []
        for name in names[k::half][:2]:
            row += [name, f"{per_class[name]:.3f}"]
        table.add_row(*row)
    Console().print(table)


@app.command()
def cache(
    config: ConfigOpt = None,
    split: Annotated[list[str] | None, typer.Option(
        help="train (the training tasks of the store and of train.extra_stores) or test; "
             "repeatable (default: both).")] = None,
    detector: Annotated[Path | None, typer.Option(
        help="Pretrained detector whose features to cache (default: train.detector), e.g. "
             "checkpoints/cpu/detector.")] = None,
    overrides: TrainSet = None,
) -> None:
    """Build the feature caches that `train` and `evaluate` read, before they need them.

    The frozen detector's encoder outputs for every frame of the config's store (`--set
    store=...`), and for the training split of the stores of train.extra_stores too. A fresh
    cache is left as it is; one that another process is building is waited for; one whose
    build was killed resumes from its last checkpoint (a minute old at most). Caches of
    different stores, or of one store's two splits (--split train, --split test), build at
    once in separate commands, one core each.
    """
    from interactron.train import feature_caches, open_store

    splits = tuple(dict.fromkeys(split or ["train", "test"]))
    if set(splits) - {"train", "test"}:
        _fail(f"--split {','.join(splits)}: choose train or test")
    cfg = _load(config, [*(overrides or []),
                         *([f"train.detector={detector}"] if detector is not None else [])])
    with _errors():
        det, _, store = open_store(cfg)
        empty = [s for s in splits if store.num_tasks(s) == 0]
        for s in empty:
            typer.echo(f"{store.root} holds no {s} tasks: nothing to cache")
        caches = feature_caches(cfg, det, store, tuple(s for s in splits if s not in empty))
    for s, built in caches.items():
        for c in built:
            typer.echo(f"{s}: {c.num_tasks} tasks, {len(c.memory)} frames, "
                       f"{_folder_bytes(c.dir) / 2**20:.0f} MiB in {c.dir}")


@app.command()
def train(
    method: Annotated[str, typer.Option(
        help="multi-frame (fusion baseline), interactron-rand (learned loss, random policy), "
             "interactron (learned loss and policy), or in-domain (the control: θ trained on "
             "the tasks with the plain detection loss, no adaptation; train.in_domain_frames "
             "first or trajectory).")],
    config: ConfigOpt = None,
    out: Annotated[Path | None, typer.Option(
        help="Run directory (default: {train.out}/{method}/seed{seed}); an existing run is "
             "resumed.")] = None,
    max_minutes: Annotated[float | None, typer.Option(
        help="Stop (with a checkpoint) after this many minutes; rerun to continue.", min=0)
                           ] = None,
    device: Annotated[str, typer.Option(
        help="cpu or cuda (under torchrun: each process its LOCAL_RANK's GPU).")] = "cpu",
    proceed: Annotated[bool, typer.Option(
        "--continue", help="Go on with an unfinished run under a changed config (refused "
                           "otherwise); the change is logged.")] = False,
    overrides: TrainSet = None,
) -> None:
    """Train a method on the stored training tasks (meta-training for Interactron).

    The first run caches the pretrained detector's encoder outputs for every stored frame
    (`interactron cache` builds them beforehand); later runs reuse them. Under `torchrun
    --nproc_per_node N -m interactron train ...` the N processes split each batch
    (train.batch_size is the whole batch) and apply the same updates; rank 0 writes the run.

    Rerunning a finished run prints its metrics and changes nothing; a run of another config
    is refused (unless --continue, for an unfinished one); one process at a time trains into
    a directory.
    """
    from interactron.allocator import keep_freed_memory

    keep_freed_memory()  # big tensors reuse freed memory: no kernel zeroing (allocator.py)
    from interactron.methods import TRAINED
    from interactron.train import run_dir
    from interactron.train import train as run_train
    from interactron.verify import check_output

    if method not in TRAINED:
        _fail(f"--method {method} cannot be trained; choose one of {', '.join(TRAINED)}")
    if device not in ("cpu", "cuda"):
        _fail(f"--device is '{device}'; choose cpu or cuda")
    cfg = _load(config, overrides)
    run = out or run_dir(cfg, method)
    done = _finished_before(run)
    with _errors(run):
        check_output(run, "train", "run", {
            "store": cfg.store, "train.detector": cfg.train.detector,
            **{f"train.extra_stores[{i}]": s for i, s in enumerate(cfg.train.extra_stores)}},
            flag="--out" if out is not None else "train.out")  # the flag or key that chose it
        metrics = run_train(cfg, method, out, max_minutes, device=device, proceed=proceed)
    if not metrics:  # a torchrun rank other than 0: rank 0 reports
        return
    if "AP50" in metrics:
        if done:
            typer.echo("already finished: nothing trained; its final evaluation:")
        _print_metrics(f"{method} (test, frame 0)", metrics)
    else:
        typer.echo(f"stopped at step {metrics['stopped_at_step']}; rerun the same command "
                   "to continue")


@app.command()
def evaluate(
    checkpoint: Annotated[Path, typer.Option(
        help="A run directory: the pretrained detector (pretrain's out) or a trained method.")],
    method: Annotated[str | None, typer.Option(
        help="single-frame, multi-frame, interactron-rand, interactron or in-domain (the "
             "control): checks that the "
             "checkpoint holds that method; tent or view-teacher (on a detector) or "
             "multi-frame-pseudo-label (on a multi-frame run): that test-time baseline around "
             "it.")] = None,
    no_adapt: Annotated[bool, typer.Option(
        "--no-adapt", help="Interactron: follow the policy but skip the test-time step "
                           "(the paper's 'no train at test' ablation).")] = False,
    store: Annotated[Path | None, typer.Option(
        help="Store to evaluate on (default: the checkpoint config's).")] = None,
    other_scenes: Annotated[bool, typer.Option(
        "--other-scenes", help="--store holds tasks of other scenes than the checkpoint's "
                               "config (e.g. data/cpu_val from configs/cpu_val.yaml), collected "
                               "with the same settings.")] = False,
    split: Annotated[str, typer.Option(help="train or test (frame 0 of every task).")] = "test",
    seed: Annotated[int | None, typer.Option(
        help="Seed of the random policy's episodes (default: the config's).", min=0,
        max=2**31 - 1)] = None,
    out: Annotated[Path | None, typer.Option(help="Write metrics (+ per class) as JSON.")] = None,
    pictures: Annotated[int, typer.Option(
        help="Also draw predictions vs ground truth of this many tasks (a PNG beside --out, "
             "else in runs/evaluate/).", min=0)] = 0,
    threshold: Annotated[float, typer.Option(help="Score threshold for pictures.")] = 0.5,
    allow_unfinished: Annotated[bool, typer.Option(
        "--allow-unfinished", help="Evaluate the last checkpoint of a run that has not "
                                   "finished (refused otherwise).")] = False,
    against: Annotated[Path | None, typer.Option(
        help="Also score this checkpoint (e.g. the detector) on the same tasks and print the "
             "gain over it, with its paired-bootstrap 95 % interval over tasks.")] = None,
    against_method: Annotated[str | None, typer.Option(
        help="Score --against as this test-time baseline around it (tent, view-teacher, "
             "multi-frame-pseudo-label), e.g. --against checkpoints/cpu/detector "
             "--against-method view-teacher.")] = None,
    overrides: Annotated[list[str] | None, typer.Option(
        "--set", help="Override a test-time value of the checkpoint's adapt section, e.g. "
                      "--set adapt.alpha=0.01 or --set view_teacher.lr=0.001 (repeatable; "
                      "--against's checkpoint keeps its own).")] = None,
) -> None:
    """COCO metrics (AP, AP50, AP75, APs/m/l, per class) on frame 0 of every task, and
    beside them the authors' evaluator's pooled AP50 / AP75 / AP (not COCO AP).

    Multi-frame methods move by their policy in each task's stored action tree, adapt where
    they do, then detect in frame 0; frames come from the detector's feature cache (beside the
    detector, or for a shipped one under ~/.cache/interactron).
    """
    import torch

    from interactron.checkpoint import is_finished
    from interactron.evaluate import evaluate as run_evaluate
    from interactron.methods import METHODS, TEST_TIME
    from interactron.verify import check_output

    if split not in ("train", "test"):
        _fail(f"--split is '{split}'; choose train or test")
    if method is not None and method not in (*METHODS, *TEST_TIME):
        _fail(f"--method {method} is no method; choose one of "
              f"{', '.join([*METHODS, *TEST_TIME])}")
    if against_method is not None and (against is None or against_method not in TEST_TIME):
        _fail("--against-method needs --against and one of " + ", ".join(TEST_TIME))
    torch.set_num_threads(1)
    with _errors(out or Path("runs") / "evaluate"):
        if out is not None:
            check_output(out, "evaluate", inputs={"--checkpoint": checkpoint, "--store": store,
                                                  "--against": against})
        values = _test_time_values(checkpoint, overrides or [])
        name, metrics, written = run_evaluate(checkpoint, method, not no_adapt, store, split,
                                              seed, out, pictures, threshold,
                                              other_scenes=other_scenes,
                                              allow_unfinished=allow_unfinished,
                                              against=against, values=values,
                                              against_method=against_method)
        if not is_finished(checkpoint):
            name += ", unfinished run"
        # tasks of other scenes are no test split of the checkpoint's: the title says whose
        where = f"{split} split of {store}, other scenes" if other_scenes else split
    _print_metrics(f"{name} ({where}, frame 0)", metrics)
    _print_per_class(metrics["per_class"])
    if against is not None:
        from interactron.stats import interval_text

        vs = metrics["against"]
        typer.echo(f"gain over {vs['method']} ({against}), points, paired-bootstrap 95 % "
                   f"interval over tasks: " + "; ".join(
                       f"{k} {interval_text(vs['gain'][k])}" for k in ("AP", "AP50", "AP75")))
    for path in written:
        typer.echo(f"wrote {path}")


def _test_time_values(checkpoint: Path, overrides: list[str]) -> dict:
    """``adapt.key=value`` and ``options.key=value`` lines as the values of those sections, by
    section, each checked over the checkpoint's config by the validator `train`'s ``--set``
    goes through (one-line errors)."""
    import dataclasses

    from interactron.checkpoint import read_config, read_meta
    from interactron.config import (
        BASELINE_SECTIONS,
        Config,
        ConfigError,
        parse_override,
        with_overrides,
    )

    sections = {s: [f.name for f in dataclasses.fields(getattr(Config(), s))]
                for s in ("adapt", "options", *BASELINE_SECTIONS)}
    given: dict[str, list[str]] = {}
    for text in overrides:
        try:
            parsed = parse_override(text)
        except ConfigError as exc:
            _fail(str(exc))
        section = next(iter(parsed))
        inner = parsed[section]
        if section not in sections or not isinstance(inner, dict) or len(inner) != 1:
            _fail(f"--set {text}: evaluate changes only test-time values, adapt.KEY=VALUE or "
                  f"options.KEY=VALUE (training values belong to interactron train)")
        key = next(iter(inner))
        if key not in sections[section]:
            _fail(f"--set {text}: {section} has no key '{key}'; choose one of "
                  f"{', '.join(sections[section])}")
        given.setdefault(section, []).append(key)
    if not given:
        return {}
    cfg = with_overrides(read_config(checkpoint, read_meta(checkpoint)), overrides,
                         str(checkpoint))
    return {s: {key: getattr(getattr(cfg, s), key) for key in keys} for s, keys in given.items()}


@app.command("run-agent")
def run_agent(
    checkpoint: Annotated[Path, typer.Option(help="A trained method's run directory.")],
    scene: Annotated[int | None, typer.Option(
        help="Test scene of the first episode (default: the first test scene).")] = None,
    episodes: Annotated[int, typer.Option(
        help="Episodes to run, one a test scene: scene, scene+1, ...", min=1)] = 1,
    seed: Annotated[int, typer.Option(help="Seed of the start views (and random policies).",
                                      min=0, max=2**31 - 1)] = 0,
    out: Annotated[Path | None, typer.Option(
        help="PNG with one row per episode (default: runs/agent/WORLD-METHOD.png, WORLD the "
             "checkpoint's store name, e.g. cpu-interactron.png).")] = None,
    threshold: Annotated[float, typer.Option(help="Score threshold to print and draw.")] = 0.5,
    allow_unfinished: Annotated[bool, typer.Option(
        "--allow-unfinished", help="Run the last checkpoint of a run that has not finished "
                                   "(refused otherwise).")] = False,
) -> None:
    """Run a trained model live in the simulator and detect the first frame's objects.

    It moves by its policy, renders each frame as it arrives, adapts on the episode where the
    method adapts, then detects the objects of frame 0, next to the frozen detector alone.
    """
    import torch

    from interactron.agent import episode_lines, episodes_sheet, run_episode, test_scenes
    from interactron.checkpoint import CheckpointError, detector_of, load_detector, require_finished
    from interactron.methods import load_method
    from interactron.sim import make_simulator
    from interactron.verify import check_output

    torch.set_num_threads(1)
    with _errors(out or Path("runs/agent")):
        if out is not None:
            check_output(_png(out), "run-agent", inputs={"--checkpoint": checkpoint})
        require_finished(checkpoint, allow_unfinished, "run")
        model = load_method(checkpoint)
        if out is None:  # named for the checkpoint's world (its store) and method, so that
            # another preset's run does not overwrite it
            out = Path("runs/agent") / f"{Path(model.cfg.store).name}-{model.name}.png"
            check_output(out, "run-agent")
        frozen = None
        if model.name != "single-frame":  # the frozen detector beside it, where it is found
            try:
                det_dir = detector_of(checkpoint)
            except CheckpointError:
                det_dir = None
            frozen = None if det_dir is None else load_detector(det_dir)[0]
        try:
            scenes = test_scenes(model.cfg.sim, scene, episodes)
        except ValueError as exc:
            _fail(str(exc))
        sim = make_simulator(model.cfg.sim)
        done = []
        try:
            for s in scenes:
                done.append(run_episode(model, s, seed, sim, frozen))
                for line in episode_lines(done[-1], model, threshold):
                    typer.echo(line)
        finally:
            sim.close()
        path = episodes_sheet(done, model, threshold, out,
                              f"{model.name}: frame 0 detections >= {threshold}")
    typer.echo(f"wrote {path}")


@app.command()
def report(
    runs: Annotated[Path, typer.Option(help="Directory of trained runs ({method}/seed*/).")
                    ] = Path("runs/cpu"),
    out: Annotated[Path, typer.Option(help="Where results.md / .json / curves.png go.")
                   ] = Path("runs/cpu/report"),
    detector: Annotated[Path | None, typer.Option(
        help="Pretrained detector for the single-frame row (default: RUNS/detector).")] = None,
    store: Annotated[Path | None, typer.Option(
        help="Store to score the rows evaluated on the spot on (the detector, no train at "
             "test, exported runs such as checkpoints/cpu), e.g. data/cpu-test from "
             "`collect --test-only` (default: each checkpoint config's store).")] = None,
) -> None:
    """The results table (mean ± std over seeds, next to the paper) and learning curves.

    Reads RUNS/METHOD/seed*/ as `train` leaves them, or RUNS/METHOD/ where it is an exported
    copy, e.g. `interactron report --runs checkpoints/cpu --store data/cpu-test`.
    """
    import torch

    from interactron.report import write_report
    from interactron.verify import check_output

    torch.set_num_threads(1)
    with _errors(out):
        check_output(out, "report", "report")
        path = write_report(runs, out, detector or runs / "detector", store)
    typer.echo((path / "results.md").read_text())
    typer.echo(f"wrote {path}")


@app.command("import-weights")
def import_weights(
    file: Annotated[Path, typer.Argument(
        help="A torch.save file: the authors' detr-dc5.pth / interactron.pt, or an official "
             "DETR-R50 checkpoint.")],
    out: Annotated[Path, typer.Option(help="The checkpoint directory to write (new).")],
    method: Annotated[str, typer.Option(
        help="What the file holds: detector (a DETR; = single-frame), single-frame, "
             "multi-frame, interactron-rand or interactron.")] = "detector",
    config: Annotated[Path, typer.Option(
        "--config", "-c", help="The config whose architecture the weights fill.")
                      ] = Path("configs/paper.yaml"),
    vocabulary: Annotated[Path | None, typer.Option(
        help="JSON list of the category names, index = class (default: category_0000 ...).")
                          ] = None,
    overrides: Annotated[list[str] | None, _set("detector.num_classes=91")] = None,
) -> None:
    """Turn published weights into a checkpoint that `evaluate` (and, a detector, `train`) read.

    The DETR maps key for key (docs/release-weights.md); Interactron's supervisor too, with
    its positions put frame-major. A file that does not fit the config is refused in one
    line naming the first mismatch; each config value set to the authors' architecture is
    printed, and each key of the file not imported. For example

    `interactron import-weights pretrained_weights/interactron.pt --method interactron --out
    runs/authors/interactron`, then `interactron evaluate --checkpoint runs/authors/interactron
    --store data/release`; or `interactron import-weights detr-r50-dc5.pth --out
    runs/coco-detr --set detector.num_classes=91 --set detector.num_queries=100`.
    """
    from interactron.verify import check_output
    from interactron.weights_import import import_weights as run_import
    from interactron.weights_import import read_categories

    cfg = _load(config, overrides)
    with _errors(out):
        check_output(out, "import-weights", "checkpoint", {"FILE": file})
        names = read_categories(vocabulary, cfg.detector.num_classes)
        path = run_import(file, method, out, cfg, names, typer.echo)
    typer.echo(f"wrote {path} ({method}, {_folder_bytes(path) / 1e6:.1f} MB)")


@app.command()
def export(
    checkpoint: Annotated[Path, typer.Option(help="A run directory (detector or method).")],
    out: Annotated[Path, typer.Option(help="Directory of the compact copy.")],
    base: Annotated[Path | None, typer.Option(
        help="An exported detector: weights equal to its are left out and read from it.")
                    ] = None,
    half: Annotated[bool, typer.Option(help="Store floats as float16.")] = True,
    paths_of: Annotated[Path | None, typer.Option(
        help="A config (e.g. configs/local.yaml) whose paths, threads and logging cadence the "
             "copy's config takes, in place of those of the run's machine; nothing it "
             "computes changes.")] = None,
) -> None:
    """A compact, inference-only copy of a checkpoint (how checkpoints/ is made).

    Leaves out the training state, and with --base the detector weights that did not change;
    `evaluate`, `run-agent` and `load_method` read the copy like the original.
    """
    from interactron.checkpoint import export_checkpoint
    from interactron.verify import check_output

    with _errors(out):
        check_output(out, "export", "checkpoint", {"--checkpoint": checkpoint, "--base": base})
        where = None if paths_of is None else load_config(paths_of)
        path = export_checkpoint(checkpoint, out, base, half, where)
    typer.echo(f"wrote {path} ({_folder_bytes(path) / 1e6:.1f} MB)")


@app.command()
def verify(
    paths: Annotated[list[Path], typer.Argument(
        help="Stores, run directories (with their feature caches) or feature caches.")],
) -> None:
    """Check every file of a store or run against the SHA-256 recorded when it was written.

    Reading does the same file by file (a damaged file is named, never used); this checks
    everything at once, e.g. after copying a store or a run.
    """
    from interactron.verify import verify as run_verify

    for path in paths:
        with _errors(path):
            typer.echo(run_verify(path))


@app.command()
def migrate(
    paths: Annotated[list[Path], typer.Argument(
        help="Stores, checkpoints, runs, feature caches, folders of them (searched at any "
             "depth) or YAML config files.")],
) -> None:
    """Upgrade what an older interactron wrote to this layout, in place: configs, stores'
    manifests, checkpoints and runs (digests, seals, a training state's config).

    Every reader takes the current layout only and names this command for an older one.
    A weights file is never rewritten. A config of layout 1 (no ``version`` key) or later is
    rewritten once; one that used an option removed
    since (measured as a tie; docs/findings.md names the commit that has it), one that does
    not validate and a checkpoint's config that differs from its recorded SHA-256 are
    refused. A link is followed: the file it names is rewritten (and listed), the link kept.
    A stopped migration is finished by running it again.
    """
    from interactron.migrate import migrate as run_migrate

    for path in paths:
        with _errors(path):
            done = run_migrate(path)
            typer.echo(f"{path}: {len(done)} file(s) upgraded"
                       + "".join(f"\n  {p}" for p in done))


@app.command()
def reproduce(
    preset: Annotated[str, typer.Option(
        help="cpu (the study: seed 0 from the shipped runs in about 7 min once the stores "
             "and feature caches exist; each seed trained, about 76 min on one thread; about "
             "15 min to collect the store where there is none yet), local (the CPU preset in "
             "the local world, configs/local.yaml: from its shipped detector and seed-0 runs; "
             "each further seed about 44 min on two threads, --no-shipped 2.7 h), mixed (the "
             "paper's protocol on the CPU world, configs/mixed.yaml: a detector pretrained on "
             "a mixture in which the task world is a minority; with --ablations in-domain) or "
             "smoke (every stage on a tiny configuration, under a minute).")] = "cpu",
    seeds: Annotated[int, typer.Option(help="Seeds of every trained method (0..N-1).", min=1,
                                       max=1000)] = 1,
    out: Annotated[Path | None, typer.Option(
        help="Where everything goes: runs, evaluations, the report and, unless --data says "
             "otherwise, the stores (default: runs/PRESET).")] = None,
    data: Annotated[Path | None, typer.Option(
        help="Where the stores go (default: OUT/data); e.g. --data data to use data/cpu, "
             "the store `interactron collect` writes.")] = None,
    ablations: Annotated[str | None, typer.Option(
        help="Comma list of no-train-at-test, tent, pseudo-label, view-teacher, "
             "repeated-first-frame, levers, transfer, frames, headroom (the ceilings: oracle "
             "step, fine-tuning, a perfect explorer, policy reach), in-domain (the controls: θ "
             "trained on the tasks with no adaptation); 'all' or 'none' (default: "
             "none for cpu, all for smoke).")
                         ] = None,
    shipped: Annotated[bool, typer.Option(
        help="Start from the shipped checkpoints (the pretrained detector, seed 0's runs) "
             "where their config and detector match; --no-shipped trains them again.")] = True,
    frames: Annotated[str | None, typer.Option(
        help="The frames ablation's trajectory lengths, a comma list, each longer than the "
             "preset's (default: 7,9 for cpu).")] = None,
    frames_tasks: Annotated[int | None, typer.Option(
        help="Training tasks of the frames ablation's deeper stores (default: 200 for cpu, "
             "whose 1000 would take ~4.8x the main store's tree frames at 7 frames and ~21x "
             "at 9; 0 = all). Below the preset's count, the preset's length is trained again "
             "on the same tasks, for as many steps, to compare with.", min=0)] = None,
    frames_seeds: Annotated[int, typer.Option(
        help="Seeds of the frames ablation's rows (0..N-1), apart from --seeds: at 200 tasks "
             "a cpu seed of its 5- and 9-frame rows trains in about 100 min on one thread.",
        min=1, max=1000)] = 1,
    overrides: StudySet = None,
) -> None:
    """Run the whole study: collect, pretrain, train every method, evaluate, ablate, report.

    Every stage is cached by the hash of its config and inputs: rerun the same command (also
    after a kill) and finished stages are skipped, interrupted ones resume.
    """
    import os

    from interactron.ablations import REGISTRY
    from interactron.reproduce import ABLATIONS, Study
    from interactron.verify import check_output

    os.environ.setdefault("OMP_NUM_THREADS", "1")
    chosen = ablations if ablations is not None else ("all" if preset == "smoke" else "none")
    names = (ABLATIONS if chosen == "all" else () if chosen == "none"
             else tuple(x.strip() for x in chosen.split(",") if x.strip()))
    with _errors(out or Path("runs") / preset):
        check_output(out or Path("runs") / preset, "reproduce", "study")
        if data is not None:
            check_output(data, "reproduce", "folder of stores", flag="--data")
        try:
            lengths = None if frames is None else tuple(
                int(x) for x in frames.split(",") if x.strip())
        except ValueError:
            _fail(f"--frames {frames}: give trajectory lengths as integers, e.g. --frames 7,9")
        study = Study(preset, out or Path("runs") / preset, seeds, names, overrides,
                      shipped=shipped, echo=typer.echo, data=data, frames=lengths,
                      frames_tasks=frames_tasks, frames_seeds=frames_seeds, registry=REGISTRY)
        path = study.run()
    typer.echo((path / "report.md").read_text())
    typer.echo(f"wrote {path}")


def main() -> None:  # pragma: no cover - console entry for `python -m interactron`
    app(prog_name="interactron")


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
