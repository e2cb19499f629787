"""Seeded fuzzing of every kind of file a store and a run hold: random byte flips and
truncations, then every command that reads that file. Each either gives the clean result (the
same metrics, pictures, files) or fails with one line that names the damaged file; never a
different result. The default run damages each kind once; the slow one four times more.

Then the inputs of every command and experiment: ``--out`` onto everything a store and a run
hold (and onto random new names), ``--set`` values of the wrong type, or not finite, for every
key, and the experiments' own flags given random values. Each command either works without
writing over or into what is there, or fails in one line that names the ``--out``, the
``--set`` or the flag."""

from __future__ import annotations

import dataclasses
import hashlib
import json
import os
import shutil
import types
import typing
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from typer.testing import CliRunner

from interactron.cli import app
from interactron.config import Config
from interactron.verify import holds

from .conftest import SMOKE, error_line, files_of, smoke_config, stopped_run, train_overrides

runner = CliRunner()


class World:
    """A store, a detector (with its test cache), a finished and a stopped multi-frame run,
    laid out under one folder that each trial copies; and the clean result of every command."""

    def __init__(self, root: Path, store: Path, detector: Path) -> None:
        from interactron.train import train

        self.root = root
        shutil.copytree(store, root / "store")
        shutil.copytree(detector, root / "runs" / "detector",
                        ignore=shutil.ignore_patterns("features"))
        self.sets = [x for o in train_overrides(root / "store", root / "runs" / "detector",
                                                root / "runs") for x in ("--set", o)]
        train(smoke_config(*train_overrides(root / "store", root / "runs" / "detector",
                                            root / "runs")), "multi-frame",
              root / "runs" / "multi-frame" / "seed0", progress=False)
        stopped_run(root / "store", root / "runs" / "detector", root / "stopped")
        clean = self.copy(root.parent / "clean")  # commands may write (resume, repair)
        (clean / "out").mkdir()
        self.clean = {name: command(self, clean) for name, command in COMMANDS.items()}

    def copy(self, to: Path) -> Path:
        shutil.copytree(self.root, to)
        return to


def _invoke(args: list[Any]) -> Any:
    return runner.invoke(app, [str(a) for a in args])


class Refused(Exception):
    """A command failed in one line (the line)."""


def _ok(res: Any) -> None:
    if res.exit_code != 0:
        raise Refused(error_line(res.exit_code, res.stderr, res.output))


def _evaluate(checkpoint: str, split: str = "test") -> Callable[[World, Path], Any]:
    def run(world: World, w: Path) -> Any:
        out = w / "out" / f"{checkpoint.replace('/', '_')}_{split}.json"
        _ok(_invoke(["evaluate", "--checkpoint", w / checkpoint, "--store", w / "store",
                     "--split", split, "--out", out]))
        return {k: v for k, v in json.loads(out.read_text()).items() if k != "checkpoint"}
    return run


def _fresh_evaluate(world: World, w: Path) -> Any:
    """The detector on a copy without its cache: the cache is built from the store's units."""
    det = w / "fresh"
    shutil.copytree(w / "runs" / "detector", det, ignore=shutil.ignore_patterns("features"))
    out = w / "out" / "fresh.json"
    _ok(_invoke(["evaluate", "--checkpoint", det, "--store", w / "store", "--out", out]))
    return {k: v for k, v in json.loads(out.read_text()).items() if k != "checkpoint"}


def _show(split: str, index: int) -> Callable[[World, Path], Any]:
    def run(world: World, w: Path) -> Any:
        out = w / "out" / f"show_{split}{index}.png"
        _ok(_invoke(["show", w / "store", "--split", split, "--index", index, "--out", out]))
        return out.read_bytes()
    return run


def _collect(world: World, w: Path) -> Any:
    _ok(_invoke(["collect", "-c", SMOKE, "--out", w / "store", "--workers", 0]))
    manifest = json.loads((w / "store" / "manifest.json").read_text())
    return ({k: v for k, v in files_of(w / "store").items() if k.endswith(".h5")
             or k.startswith("coco/")}, manifest["checksums"], manifest["coco_checksums"])


def _export(checkpoint: str) -> Callable[[World, Path], Any]:
    def run(world: World, w: Path) -> Any:
        out = w / "out" / f"export_{checkpoint.replace('/', '_')}"
        _ok(_invoke(["export", "--checkpoint", w / checkpoint, "--out", out, "--no-half"]))
        return {k: v for k, v in files_of(out).items() if k != "meta.json"}, json.loads(
            (out / "meta.json").read_text()).get("categories")
    return run


def _pretrain_again(world: World, w: Path) -> Any:
    res = _invoke(["pretrain", "-c", SMOKE, "--store", w / "store", "--out",
                   w / "runs" / "detector"])
    _ok(res)
    return res.stdout


def _train_again(world: World, w: Path) -> Any:
    res = _invoke(["train", "--method", "multi-frame", "-c", SMOKE, *world.sets, "--out",
                   w / "runs" / "multi-frame" / "seed0"])
    _ok(res)
    return res.stdout


def _resume(world: World, w: Path) -> Any:
    run = w / "stopped" / "run"
    _ok(_invoke(["train", "--method", "multi-frame", "-c", SMOKE, *world.sets, "--out", run]))
    from interactron.checkpoint import read_weights, weights_digest

    return (json.loads((run / "test_metrics.json").read_text()),
            weights_digest(read_weights(run / "model.safetensors")))


def _migrate(world: World, w: Path) -> Any:
    res = _invoke(["migrate", w / RUN])
    _ok(res)
    return res.stdout.split(": ", 1)[1]  # a run of this layout: left as it is


def _report(world: World, w: Path) -> Any:
    _ok(_invoke(["report", "--runs", w / "runs", "--out", w / "out" / "report"]))
    return json.loads((w / "out" / "report" / "results.json").read_text())["summary"]


COMMANDS: dict[str, Callable[[World, Path], Any]] = {
    "evaluate detector": _evaluate("runs/detector"),
    "evaluate detector, train split": _evaluate("runs/detector", "train"),
    "evaluate run": _evaluate("runs/multi-frame/seed0"),
    "evaluate fresh detector": _fresh_evaluate,
    "show test 1": _show("test", 1), "show train 0": _show("train", 0),
    "show pretrain 0": _show("pretrain", 0), "collect": _collect,
    "export detector": _export("runs/detector"), "export run": _export("runs/multi-frame/seed0"),
    "pretrain again": _pretrain_again, "train again": _train_again, "resume": _resume,
    "report": _report, "migrate run": _migrate,
}
DET = "runs/detector"
RUN = "runs/multi-frame/seed0"
KINDS: dict[str, list[str]] = {  # a file (a glob under the world) -> the commands that read it
    "store/pretrain/shard_00000.h5": ["show pretrain 0", "collect"],
    "store/train/task_00000.h5": ["show train 0", "collect"],
    "store/test/task_00001.h5": ["show test 1", "evaluate fresh detector", "collect"],
    "store/coco/test_frame0.json": ["evaluate detector", "collect"],
    "store/coco/train_frame0.json": ["evaluate detector, train split", "collect"],
    "store/coco/pretrain.json": ["collect"],
    "store/manifest.json": ["evaluate detector", "show test 1", "collect"],
    "store/progress.json": ["collect"], "store/units.sha256": ["collect"],
    "store/.lock": ["collect"],
    f"{DET}/model.safetensors": ["evaluate detector", "export detector", "report"],
    f"{DET}/meta.json": ["evaluate detector", "export detector", "pretrain again"],
    f"{DET}/config.yaml": ["evaluate detector", "export detector", "pretrain again"],
    f"{DET}/test_metrics.json": ["pretrain again"],
    f"{DET}/state.pt": ["pretrain again"], f"{DET}/log.jsonl": ["pretrain again"],
    f"{DET}/curve.png": ["pretrain again"],
    **{f"{DET}/features/*/test/{name}": ["evaluate detector", "evaluate run"]
       for name in ("memory.npy", "ref.npy", "boxes.npy", "labels.npy", "state_offsets.npy",
                    "box_offsets.npy", "transitions.npy", "meta.json")},
    f"{RUN}/model.safetensors": ["evaluate run", "export run", "report"],
    f"{RUN}/meta.json": ["evaluate run", "export run", "report", "train again", "migrate run"],
    f"{RUN}/config.yaml": ["evaluate run", "export run", "report", "train again",
                           "migrate run"],
    f"{RUN}/test_metrics.json": ["report", "train again"],
    f"{RUN}/log.jsonl": ["report"], f"{RUN}/state.pt": ["train again"],
    f"{RUN}/tb/*": ["report"],
    **{f"stopped/run/{name}": ["resume"] for name in (
        "state.pt", "model.safetensors", "meta.json", "config.yaml", "log.jsonl")},
}


def damage(path: Path, rng: np.random.Generator) -> str:
    """Flip 1-32 random bytes of ``path`` or cut it short; what was done."""
    data = bytearray(path.read_bytes())
    if not data or rng.random() < 0.3:
        size = int(rng.integers(0, max(1, len(data))))
        path.write_bytes(bytes(data[:size]))
        return f"truncated to {size} of {len(data)} bytes"
    positions = rng.choice(len(data), size=min(len(data), int(rng.integers(1, 33))),
                           replace=False)
    for p in positions:
        data[p] ^= int(rng.integers(1, 256))
    path.write_bytes(bytes(data))
    return f"{len(positions)} bytes flipped"


def check(world: World, kind: str, trial: int, tmp: Path) -> list[str]:
    """Damage one file of a copy of ``world`` and run every command that reads it."""
    rng = np.random.default_rng([int.from_bytes(hashlib.sha256(kind.encode()).digest()[:4],
                                                "little"), trial])
    w = world.copy(tmp / f"w{trial}")
    (w / "out").mkdir()
    target = sorted(w.glob(kind))[0]
    done = damage(target, rng)
    seen = []
    for name in KINDS[kind]:
        try:
            got = COMMANDS[name](world, w)
        except Refused as exc:
            line = str(exc)
            assert str(target) in line, f"{kind} ({done}): {name} names another file: {line}"
            seen.append(f"{name}: refused")
            if name == "collect":
                break  # a refused repair leaves the store as it found it
            continue
        assert got == world.clean[name], f"{kind} ({done}): {name} gave another result"
        seen.append(f"{name}: clean")
    shutil.rmtree(w)
    return seen


@pytest.fixture(scope="module")
def world(smoke_store: Path, smoke_detector: Path,
          tmp_path_factory: pytest.TempPathFactory) -> World:
    return World(tmp_path_factory.mktemp("fuzz") / "world", smoke_store, smoke_detector)


def _fuzz(world: World, tmp: Path, trials: range) -> None:
    outcomes: dict[str, int] = {}
    for kind in KINDS:
        for trial in trials:
            for seen in check(world, kind, trial, tmp):
                outcomes[seen.split(": ")[1]] = outcomes.get(seen.split(": ")[1], 0) + 1
    assert outcomes.get("refused", 0) > 10 and outcomes.get("clean", 0) > 10, outcomes


def test_damaged_files_are_named_or_harmless(world: World, tmp_path: Path) -> None:
    _fuzz(world, tmp_path, range(int(os.environ.get("INTERACTRON_FUZZ_TRIALS", "1"))))


@pytest.mark.slow
def test_damaged_files_are_named_or_harmless_long(world: World, tmp_path: Path) -> None:
    _fuzz(world, tmp_path, range(1, 5))


# --- --out targets and --set values of every command ---------------------------------------
def _sets(w: Path) -> list[str]:
    return [x for o in train_overrides(w / "store", w / DET, w / "runs") for x in ("--set", o)]


OUTS: dict[str, tuple[str | None, Callable[[Path, Path], list[Any]]]] = {
    # command -> (what it writes into --out: a kind of folder, None: a file; its arguments)
    "collect": ("store", lambda w, t: ["collect", "-c", SMOKE, "--out", t, "--workers", 0]),
    "merge-stores": ("store", lambda w, t: ["merge-stores", t, w / "store"]),
    "pretrain": ("run", lambda w, t: ["pretrain", "-c", SMOKE, "--store", w / "store", "--out",
                                      t]),
    "train": ("run", lambda w, t: ["train", "--method", "multi-frame", "-c", SMOKE, *_sets(w),
                                   "--out", t]),
    "evaluate": (None, lambda w, t: ["evaluate", "--checkpoint", w / RUN, "--store",
                                     w / "store", "--out", t]),
    "show": (None, lambda w, t: ["show", w / "store", "--out", t]),
    "run-agent": (None, lambda w, t: ["run-agent", "--checkpoint", w / RUN, "--out", t]),
    "report": ("report", lambda w, t: ["report", "--runs", w / "runs", "--out", t]),
    "export": ("checkpoint", lambda w, t: ["export", "--checkpoint", w / RUN, "--out", t]),
    "reproduce": ("study", lambda w, t: ["reproduce", "--preset", "smoke", "--out", t]),
}
FRESH = ("evaluate", "show", "export", "report")  # cheap enough to run on new names


def _occupied(w: Path, command: str, rng: np.random.Generator) -> list[Path]:
    """--out targets where something is: every kind of folder (the stopped run but for
    train, which resumes it), folders and files inside them, a path under a file, and one
    file of the world at random."""
    files = sorted(p for p in w.rglob("*") if p.is_file() and p.name != ".lock")
    return [w / "store", w / DET, w / RUN, *([w / "stopped" / "run"] if command != "train"
                                             else []),
            sorted((w / DET / "features").glob("*/test"))[0], w / "store" / "train",
            w / RUN / "tb", w / RUN / "meta.json", w / "store" / "manifest.json",
            w / "store" / "manifest.json" / "x", files[int(rng.integers(len(files)))]]


def _fresh(w: Path, rng: np.random.Generator) -> Path:
    """A new name under ``w/out`` of random length (up to past what a file system allows)."""
    chars = "abcdefghijklmnopqrstuvwxyz0123456789_-."
    stem = "".join(rng.choice(list(chars), size=int(rng.integers(1, 300))))
    return w / "out" / (stem + str(rng.choice([".json", ".png", "", ".jpg"])))


def _out_trial(w: Path, command: str, target: Path) -> str:
    """Run ``command`` with ``--out target``: one line naming the target, or done without
    changing a file of the world or adding one to a folder of another kind."""
    makes, args = OUTS[command]
    before = files_of(w)
    kinds = {d: holds(d) for d in [w, *w.rglob("*")] if d.is_dir()}
    res = _invoke(args(w, target))
    after = files_of(w)
    changed = [f for f in before if after.get(f) != before[f]]
    assert not changed, f"{command} --out {target} wrote over {changed[:3]}"
    for new in set(after) - set(before):
        folder = (w / new).parent
        assert kinds.get(folder) is None or (folder == target and kinds[folder] == makes), (
            f"{command} --out {target} wrote {new} into {kinds.get(folder)} {folder}")
    if res.exit_code == 0:
        return "done"
    line = error_line(res.exit_code, res.stderr, res.output)
    assert str(target) in line, f"{command} --out {target}: {line}"
    return "refused"


def test_out_never_writes_over_an_input_or_into_another_kind(world: World,
                                                              tmp_path: Path) -> None:
    w = world.copy(tmp_path / "w")
    seen: dict[str, int] = {}
    for trial in range(int(os.environ.get("INTERACTRON_FUZZ_TRIALS", "1"))):
        rng = np.random.default_rng([41, trial])
        for command in OUTS:
            targets = _occupied(w, command, rng) + ([_fresh(w, rng)] if command in FRESH else [])
            for target in targets:
                outcome = _out_trial(w, command, target)
                seen[outcome] = seen.get(outcome, 0) + 1
    assert seen.get("refused", 0) > 50 and seen.get("done", 0) >= 3, seen


def _fields(section: type, prefix: str = "") -> list[tuple[str, Any]]:
    """(dotted key, type) of every field of a config dataclass, sections flattened."""
    out = []
    for f in dataclasses.fields(section):
        tp = typing.get_type_hints(section)[f.name]
        out += (_fields(tp, f"{prefix}{f.name}.") if dataclasses.is_dataclass(tp)
                else [(f"{prefix}{f.name}", tp)])
    return out


def _bad_values(tp: Any) -> list[str]:
    """--set values (YAML) that a field of type ``tp`` must refuse: wrong types, non-finite."""
    origin = typing.get_origin(tp)
    if origin in (typing.Union, types.UnionType):
        (tp,) = [a for a in typing.get_args(tp) if a is not type(None)]
        origin = typing.get_origin(tp)
    if origin is typing.Literal:
        return ["bogus", "1", "[x]"]
    if origin is list:
        return ["abc", "1", "{a: 1}", "[[1]]"]
    return {bool: ["maybe", "2", "1.5", "[true]"],
            int: ["1.5", "abc", "nan", "[1]", "true", "{a: 1}"],
            float: ["abc", "nan", ".inf", "-.inf", "[1, 2]", "true", "{a: 1}"],
            str: ["1", "[1]", "{a: 1}"]}[tp]


SETS: dict[str, Callable[[Path], list[Any]]] = {  # command -> its arguments but the --set
    "collect": lambda w: ["collect", "-c", SMOKE, "--out", w / "out" / "c", "--workers", 0],
    "pretrain": lambda w: ["pretrain", "-c", SMOKE, "--store", w / "store", "--out",
                           w / "out" / "p"],
    "cache": lambda w: ["cache", "-c", SMOKE, "--detector", w / DET, "--set",
                        f"store={w / 'store'}"],
    "train": lambda w: ["train", "--method", "multi-frame", "-c", SMOKE, *_sets(w), "--out",
                        w / "out" / "t"],
    "evaluate": lambda w: ["evaluate", "--checkpoint", w / RUN, "--store", w / "store",
                           "--out", w / "out" / "e.json"],
    "reproduce": lambda w: ["reproduce", "--preset", "smoke", "--out", w / "out" / "r"],
}


def test_set_values_are_checked_by_every_command(world: World, tmp_path: Path) -> None:
    w = world.copy(tmp_path / "w")
    (w / "out").mkdir()
    every = _fields(Config)
    assert len(every) > 100
    before = files_of(w)
    for trial in range(6 * int(os.environ.get("INTERACTRON_FUZZ_TRIALS", "1"))):
        rng = np.random.default_rng([41, 2, trial])
        for command, args in SETS.items():
            keys = [(k, tp) for k, tp in every if command != "evaluate" or k.startswith(
                "adapt.")]
            key, tp = keys[int(rng.integers(len(keys)))]
            values = _bad_values(tp)
            setting = f"{key}={values[int(rng.integers(len(values)))]}"
            res = _invoke([*args(w), "--set", setting])
            line = error_line(res.exit_code, res.stderr, res.output)
            assert line.startswith(f"error: --set {setting}: "), (command, line)
            assert files_of(w) == before and not any((w / "out").iterdir()), (command, setting)


# --- the experiments' flags ----------------------------------------------------------------
EXPERIMENT_OUTS: dict[str, Callable[[Path], list[Any]]] = {  # experiment -> its arguments
    "policy_reach": lambda w: ["policy_reach", "--store", w / "store", "--detector", w / DET],
    "gate": lambda w: ["gate", "--store", w / "store", "--detector", w / DET, "--skip-views",
                       "--resamples", 20],
}


def _experiment(args: list[Any], capsys: pytest.CaptureFixture[str]) -> str | None:
    """Run an experiment in this process: None when it is done, else its one error line."""
    from interactron.experiments.__main__ import main as run_experiment

    code = run_experiment([str(a) for a in args])
    err = capsys.readouterr().err
    return None if code == 0 else error_line(code, err)


def test_an_experiments_out_never_writes_over_an_input_or_into_another_kind(
        world: World, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    w = world.copy(tmp_path / "w")
    (w / "out").mkdir()
    seen: dict[str, int] = {}
    for trial in range(int(os.environ.get("INTERACTRON_FUZZ_TRIALS", "1"))):
        rng = np.random.default_rng([52, trial])
        for name, args in EXPERIMENT_OUTS.items():
            for target in [*_occupied(w, name, rng), w / "out" / f"{name}{trial}.json"]:
                before = files_of(w)
                line = _experiment([*args(w), "--out", target], capsys)
                after = files_of(w)
                assert all(after.get(f) == before[f] for f in before), (name, target)
                assert set(after) - set(before) <= (
                    {str(target.relative_to(w))} if line is None else set()), (name, target)
                assert line is None or str(target) in line, (name, target, line)
                seen["done" if line is None else "refused"] = seen.get(
                    "done" if line is None else "refused", 0) + 1
    assert seen.get("refused", 0) >= 20 and seen.get("done", 0) >= 2, seen


def test_the_experiments_flags_take_no_bad_value(
        world: World, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """Random --parts, missing stores and detectors, a folder as --config: one line each,
    naming what it refuses; nothing written."""
    w = world.copy(tmp_path / "w")
    (w / "out").mkdir()
    out = w / "out" / "r.json"
    rng = np.random.default_rng([52, 1])
    word = "".join(rng.choice(list("abcxyz_,"), size=int(rng.integers(1, 12))))
    base = ["--store", w / "store", "--detector", w / DET, "--config", SMOKE, "--out", out]
    trials = [(["headroom", *base, "--parts", word or ","], "--parts"),
              (["headroom", *base, "--parts", "policy,oracle,x" + word], "--parts"),
              (["gate", *base[:4], "--out", out, "--skip-views", "--store", w / "nope"],
               str(w / "nope")),
              (["gate", "--store", w / "store", "--detector", w / "store", "--skip-views",
                "--out", out], str(w / "store")),
              (["headroom", *base[:4], "--config", w / "store", "--out", out, "--parts",
                "oracle"], str(w / "store"))]
    for args, named in trials:
        line = _experiment(args, capsys)
        assert line is not None and named in line, (args, line)
        assert not out.exists(), args
