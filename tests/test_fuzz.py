"""Seeded fuzzing of every kind of file a store and a run hold: random byte flips and
truncations, then every command that reads that file. Each either gives the clean result (the
same metrics, pictures, files) or fails with one line that names the damaged file; never a
different result. The default run damages each kind once; the slow one four times more."""

from __future__ import annotations

import hashlib
import json
import os
import shutil
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from typer.testing import CliRunner

from interactron.cli import app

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
    "report": _report,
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
    f"{RUN}/meta.json": ["evaluate run", "export run", "report", "train again"],
    f"{RUN}/config.yaml": ["evaluate run", "export run", "report", "train again"],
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
