"""Issue 13, each case injected for real: nothing silently wrong, one writer at a time.

Numbered as in the issue; every refusal is checked for its line, exit code 2 and that nothing
already written changed (the bytes of every file but the lock's).
"""

from __future__ import annotations

import dataclasses
import json
import math
import os
import shutil
import signal
import subprocess
import sys
import time
import typing
from pathlib import Path

import pytest
from typer.testing import CliRunner

from interactron.checkpoint import read_config
from interactron.cli import app
from interactron.config import Config, ConfigError, load_config
from interactron.data.collect import collect
from interactron.data.store import Store, unit_path
from interactron.integrity import sealed_json, sha256_bytes
from interactron.runlog import read_log

from .conftest import ROOT, SMOKE, error_line, files_of, smoke_config, stopped_run, train_overrides

runner = CliRunner()
ENV = {**os.environ, "OMP_NUM_THREADS": "1", "PYTHONPATH": str(ROOT / "src"),
       "PYTHONDONTWRITEBYTECODE": "1"}


def cli(*args: object):
    return runner.invoke(app, [str(a) for a in args])


def fails(*args: object) -> str:
    """Run a command that must be refused; its one error line."""
    res = cli(*args)
    return error_line(res.exit_code, res.stderr, res.output)


def sets(store: Path, detector: Path, out: Path) -> list[str]:
    return [x for o in train_overrides(store, detector, out) for x in ("--set", o)]


def flip(path: Path, at: float = 0.5, n: int = 32) -> None:
    """Invert ``n`` bytes of ``path`` from fraction ``at`` of its length."""
    data = bytearray(path.read_bytes())
    start = int(len(data) * at)
    for i in range(start, min(len(data), start + n)):
        data[i] ^= 0xFF
    path.write_bytes(bytes(data))


def wait_for(condition: typing.Callable[[], bool], what: str, seconds: float = 120) -> None:
    """Poll ``condition`` until it holds (a deadline against a hang, not a timing claim)."""
    deadline = time.time() + seconds
    while not condition():
        assert time.time() < deadline, f"gave up waiting for {what}"
        time.sleep(0.05)


def holds_lock(directory: Path, pid: int) -> bool:
    lock = directory / ".lock"
    return lock.is_file() and lock.read_text().startswith(f"{pid} ")


# --- 1: a damaged unit file is named, never read; collect renders it again ------------------
def test_1_a_damaged_unit_is_named_and_collect_renders_it_again(
        smoke_store: Path, smoke_detector: Path, tmp_path: Path) -> None:
    store, det = tmp_path / "store", tmp_path / "det"
    shutil.copytree(smoke_store, store)
    shutil.copytree(smoke_detector, det, ignore=shutil.ignore_patterns("features"))
    assert cli("evaluate", "--checkpoint", smoke_detector, "--store", smoke_store, "--out",
               tmp_path / "clean.json").exit_code == 0
    clean = json.loads((tmp_path / "clean.json").read_text())
    unit, shard = unit_path(store, "test", 0), unit_path(store, "pretrain", 1)
    flip(unit)  # 32 bytes of its image data
    flip(shard)
    before = files_of(store)
    line = fails("evaluate", "--checkpoint", det, "--store", store, "--out", tmp_path / "m.json")
    assert f"{unit} is damaged (its SHA-256 differs from the manifest's); rerun the " \
        "`interactron collect` that made the store" in line
    line = fails("train", "--method", "multi-frame", "-c", SMOKE,
                 *sets(store, det, tmp_path), "--out", tmp_path / "run")
    assert f"{unit} is damaged" in line
    line = fails("pretrain", "-c", SMOKE, "--store", store, "--out", tmp_path / "p")
    assert f"{shard} is damaged" in line
    assert files_of(store) == before and not (tmp_path / "m.json").exists()
    assert not (tmp_path / "run" / "meta.json").exists() and not (tmp_path / "p" / "meta.json"
                                                                   ).exists()
    assert not list(det.glob("features/*/test/meta.json")), "no cache of the damaged split"
    # the advice holds: the rerun renders both again, the manifest (and its digest) as it was
    res = cli("collect", "-c", SMOKE, "--out", store, "--workers", 0)
    assert res.exit_code == 0, res.output
    assert files_of(store) == files_of(smoke_store)
    res = cli("evaluate", "--checkpoint", det, "--store", store, "--out", tmp_path / "m.json")
    assert res.exit_code == 0 and json.loads((tmp_path / "m.json").read_text())["AP50"] == \
        clean["AP50"]


def test_1_an_unfinished_collection_adopts_no_damaged_or_stray_file(
        smoke_store: Path, tmp_path: Path) -> None:
    part = tmp_path / "part"  # as a kill before the manifest leaves a collection
    shutil.copytree(smoke_store, part)
    (part / "manifest.json").unlink()
    flip(unit_path(part, "train", 1))  # damaged after it was written
    stray = unit_path(part, "train", 2)  # a file no worker of this collection wrote
    stray.write_bytes(unit_path(part, "train", 0).read_bytes())
    log = part / "units.sha256"
    log.write_text("".join(ln + "\n" for ln in log.read_text().splitlines()
                           if not ln.endswith(str(stray.relative_to(part)))))
    manifest = collect(smoke_config(), part, workers=0, progress=False)
    assert manifest["checksums"] == json.loads((smoke_store / "manifest.json").read_text())[
        "checksums"]
    clean = files_of(smoke_store)
    assert {k: v for k, v in files_of(part).items() if k != "manifest.json"} == {
        k: v for k, v in clean.items() if k != "manifest.json"}  # a new manifest: its time


# --- 2: collect's workers die with it; a store holds units of one identity ------------------
def _children(pid: int) -> list[int]:
    """Living processes whose parent is ``pid``."""
    out = []
    for stat in Path("/proc").glob("[0-9]*/stat"):
        try:
            fields = stat.read_text().rsplit(")", 1)[1].split()
        except OSError:
            continue
        if int(fields[1]) == pid and fields[0] != "Z":
            out.append(int(stat.parent.name))
    return out


def _alive(pid: int) -> bool:
    try:
        return Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0] != "Z"
    except OSError:
        return False


@pytest.mark.skipif(not Path("/proc/self/stat").is_file(), reason="reads /proc (Linux)")
def test_2_workers_die_with_collect_and_a_new_store_holds_only_its_own_units(
        tmp_path: Path) -> None:
    root = tmp_path / "store"
    cmd = [sys.executable, "-m", "interactron", "collect", "-c", str(SMOKE), "--out", str(root),
           "--workers", "2", "--set", "collect.n_train_tasks=40"]
    proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, env=ENV)
    wait_for(lambda: len(list(root.glob("*/*.h5"))) >= 1, "the first unit")
    workers = _children(proc.pid)
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    assert workers, "the pool had workers"
    wait_for(lambda: not any(_alive(w) for w in workers), "the workers to die", 60)
    assert not (root / "manifest.json").exists()
    shutil.rmtree(root)  # as in the issue: a new collection of another seed into that path
    manifest = collect(smoke_config("seed=1"), root, workers=0, progress=False)
    fresh = collect(smoke_config("seed=1"), tmp_path / "fresh", workers=0, progress=False)
    assert manifest["checksums"] == fresh["checksums"]
    assert {p.relative_to(root) for p in root.rglob("*.h5")} == {
        p.relative_to(tmp_path / "fresh") for p in (tmp_path / "fresh").rglob("*.h5")}


# --- 3: another config over a run is refused unless --continue ------------------------------
def test_3_another_config_over_a_run_is_refused_unless_continue(
        smoke_store: Path, smoke_detector: Path, tmp_path: Path) -> None:
    run = stopped_run(smoke_store, smoke_detector, tmp_path)
    train = ["train", "--method", "multi-frame", "-c", SMOKE,
             *sets(smoke_store, smoke_detector, tmp_path), "--out", run]
    before = files_of(run)
    line = fails(*train, "--set", "train.lr_supervisor=0.5")
    assert f"{run} holds a run of another config (train.lr_supervisor is 0.0003 in the run " \
        "but 0.5 in the config)" in line and "pass --continue" in line
    assert files_of(run) == before
    res = cli(*train, "--set", "train.lr_supervisor=0.5", "--continue")  # asked explicitly
    assert res.exit_code == 0, res.output
    assert read_config(run).train.lr_supervisor == 0.5
    changes = [e for e in read_log(run / "log.jsonl") if "continued_with_another_config" in e]
    assert len(changes) == 1 and changes[0]["step"] == 2
    # finished: the same command again changes nothing; another config is refused, always
    before = files_of(run)
    res = cli(*train, "--set", "train.lr_supervisor=0.5")
    assert res.exit_code == 0 and "AP50" in res.output and files_of(run) == before
    for extra in ([], ["--continue"]):
        line = fails(*train, "--set", "train.lr_supervisor=0.5", "--set", "train.epochs=60",
                     *extra)
        assert "holds a finished run of another config (train.epochs is 3 in the run but 60" \
            in line and "train into another --out" in line
    assert files_of(run) == before


def test_3_a_run_killed_in_its_first_checkpoint_keeps_its_config(
        smoke_store: Path, smoke_detector: Path, tmp_path: Path) -> None:
    run = stopped_run(smoke_store, smoke_detector, tmp_path)
    for name in ("model.safetensors", "config.yaml", "meta.json"):  # state.pt is written first
        (run / name).unlink()
    before = files_of(run)
    line = fails("train", "--method", "multi-frame", "-c", SMOKE,
                 *sets(smoke_store, smoke_detector, tmp_path), "--out", run, "--set",
                 "train.lr_detector=0.5")
    assert "holds a run of another config (train.lr_detector is 0.0001 in the run" in line
    assert files_of(run) == before


def test_3_a_finished_detector_is_left_as_it_is(smoke_store: Path, smoke_detector: Path,
                                                tmp_path: Path) -> None:
    det = tmp_path / "det"
    shutil.copytree(smoke_detector, det, ignore=shutil.ignore_patterns("features"))
    before = files_of(det)
    pretrain = ["pretrain", "-c", SMOKE, "--store", smoke_store, "--out", det]
    line = fails(*pretrain, "--set", "pretrain.lr=0.1")
    assert "holds a finished run of another config (pretrain.lr is 0.0004 in the run" in line
    res = cli(*pretrain)
    assert res.exit_code == 0 and "AP50" in res.output and files_of(det) == before
    line = fails("train", "--method", "interactron", "-c", SMOKE,
                 *sets(smoke_store, smoke_detector, tmp_path), "--out", det)
    assert f"{det} holds a detector run, not interactron" in line and files_of(det) == before


# --- 4: one writer at a time: run directory, store, feature cache ---------------------------
def test_4_a_second_writer_is_refused_naming_the_first(smoke_store: Path, smoke_detector: Path,
                                                       tmp_path: Path) -> None:
    run = tmp_path / "run"
    train = ["train", "--method", "multi-frame", "-c", str(SMOKE),
             *sets(smoke_store, smoke_detector, tmp_path), "--out", str(run)]
    first = subprocess.Popen([sys.executable, "-m", "interactron", *train, "--set",
                              "train.epochs=100000", "--set", "train.eval_every=0"],
                             stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, env=ENV)
    store = tmp_path / "store"
    collecting = subprocess.Popen([sys.executable, "-m", "interactron", "collect", "-c",
                                   str(SMOKE), "--out", str(store), "--workers", "0", "--set",
                                   "collect.n_train_tasks=100"],
                                  stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, env=ENV)
    try:
        wait_for(lambda: holds_lock(run, first.pid), "the first train's lock")
        wait_for(lambda: (run / "log.jsonl").is_file(), "the first train's log")
        for method in ("multi-frame", "interactron"):  # the same command, or another method
            line = fails(*train[:2], method, *train[3:], "--set", "train.epochs=100000",
                         "--set", "train.eval_every=0")
            assert f"run directory {run} is being written by pid {first.pid} (`interactron " \
                "train --method multi-frame" in line
        wait_for(lambda: holds_lock(store, collecting.pid), "the collection's lock")
        line = fails("collect", "-c", SMOKE, "--out", store, "--workers", 0, "--set",
                     "collect.n_train_tasks=100")
        assert f"store {store} is being written by pid {collecting.pid}" in line
    finally:
        for proc in (first, collecting):
            proc.send_signal(signal.SIGKILL)
            proc.wait()
    log = run / "log.jsonl"  # the kill may have cut its last line: the next run drops it
    whole = log.read_bytes()[: log.read_bytes().rfind(b"\n") + 1]
    log.write_bytes(whole)
    steps = [e["step"] for e in read_log(log) if "loss" in e]
    assert steps and steps == sorted(set(steps)), "one writer: no step logged twice"


def test_4_a_second_builder_of_a_feature_cache_waits_for_the_first(
        smoke_store: Path, smoke_detector: Path, tmp_path: Path) -> None:
    from interactron.data.features import cache_lock, find_cache

    det = tmp_path / "det"
    shutil.copytree(smoke_detector, det, ignore=shutil.ignore_patterns("features"))
    folder = cache_lock(find_cache(det, Store(smoke_store), "test", "float16"))
    hold = ("import sys, time; from pathlib import Path; from interactron.locks import "
            "exclusive\nwith exclusive(Path(sys.argv[1]), 'the feature cache'):\n"
            "    (Path(sys.argv[1]) / 'held').touch(); time.sleep(600)")
    holder = subprocess.Popen([sys.executable, "-c", hold, str(folder)], env=ENV)
    errors = tmp_path / "stderr"
    with open(errors, "w") as err:
        second = subprocess.Popen([sys.executable, "-m", "interactron", "evaluate",
                                   "--checkpoint", str(det), "--store", str(smoke_store),
                                   "--out", str(tmp_path / "m.json")],
                                  stdout=subprocess.DEVNULL, stderr=err, env=ENV)
        try:
            wait_for(lambda: (folder / "held").is_file(), "the holder")
            wait_for(lambda: f"waiting for pid {holder.pid}" in errors.read_text(),
                     "the second builder to wait")
            assert second.poll() is None and not (tmp_path / "m.json").exists()
            # while the test split's builder is held, the train split's builds beside it
            res = cli("cache", "-c", SMOKE, "--detector", det, "--split", "train", "--set",
                      f"store={smoke_store}")
            assert res.exit_code == 0, res.output
            train = find_cache(det, Store(smoke_store), "train", "float16")
            assert (train / "meta.json").is_file() and second.poll() is None
        finally:
            holder.send_signal(signal.SIGKILL)
            holder.wait()
        assert second.wait(timeout=300) == 0, errors.read_text()
    res = cli("evaluate", "--checkpoint", smoke_detector, "--store", smoke_store, "--out",
              tmp_path / "clean.json")
    assert res.exit_code == 0
    assert json.loads((tmp_path / "m.json").read_text())["AP50"] == json.loads(
        (tmp_path / "clean.json").read_text())["AP50"]


# --- 5: a store is checked against the config of every command that reads it ---------------
@pytest.fixture(scope="module")
def deep_store(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """Smoke tasks with depth-3 trees (4 frames), no pretraining frames."""
    root = tmp_path_factory.mktemp("deep") / "deep"
    collect(smoke_config(*DEEP), root, workers=0, progress=False)
    return root


DEEP = ("collect.depth=3", "collect.n_pretrain_frames=0", "collect.n_train_tasks=2")


def test_5_a_store_of_another_depth_is_refused(smoke_store: Path, smoke_detector: Path,
                                               deep_store: Path, tmp_path: Path) -> None:
    line = fails("train", "--method", "multi-frame", "-c", SMOKE,
                 *sets(deep_store, smoke_detector, tmp_path), "--out", tmp_path / "r")
    assert f"store {deep_store} was collected with another config: collect.depth is 3 in the " \
        "store but 2 in the config" in line
    assert not (tmp_path / "r" / "meta.json").exists()
    deep_sets = [x for o in DEEP for x in ("--set", o)]
    res = cli("train", "--method", "multi-frame", "-c", SMOKE, *deep_sets,
              *sets(deep_store, smoke_detector, tmp_path), "--out", tmp_path / "four")
    assert res.exit_code == 0, res.output
    line = fails("evaluate", "--checkpoint", tmp_path / "four", "--store", smoke_store)
    assert "holds other test tasks than the checkpoint's config: collect.depth is 2 in the " \
        "store but 3 in the config" in line
    # a 4-frame run whose config says depth 2 (as the old code let train make one)
    old = tmp_path / "old"
    shutil.copytree(tmp_path / "four", old)
    text = (old / "config.yaml").read_text().replace("depth: 3", "depth: 2")
    text = text.replace("n_pretrain_frames: 0", "n_pretrain_frames: 12").replace(
        "n_train_tasks: 2", "n_train_tasks: 3")
    (old / "config.yaml").write_text(text)
    meta = json.loads((old / "meta.json").read_text())
    (old / "meta.json").write_bytes(sealed_json({**meta,
                                                 "config_sha256": sha256_bytes(text.encode())}))
    line = fails("evaluate", "--checkpoint", old, "--store", smoke_store)
    assert f"store {smoke_store} holds trees of depth 2 (3 frames a task) but {old} takes 4 " \
        "frames" in line


# --- 6: every numeric field is checked (range, finite) --------------------------------------
def _numeric_fields() -> list[tuple[str, type]]:
    out: list[tuple[str, type]] = [("seed", int)]
    for f in dataclasses.fields(Config):
        if dataclasses.is_dataclass(f.default_factory):  # type: ignore[arg-type]
            section = typing.get_type_hints(Config)[f.name]
            for g, tp in typing.get_type_hints(section).items():
                if tp in (int, float):
                    out.append((f"{f.name}.{g}", tp))
    return out


def test_6_every_numeric_field_is_checked() -> None:
    fields = _numeric_fields()
    assert len(fields) > 70
    for key, tp in fields:
        for value in ["-1"] if tp is int else [".nan", ".inf", "-.inf"]:
            with pytest.raises(ConfigError, match=rf"^--set {key}={value}: "):
                load_config(SMOKE, [f"{key}={value}"])
    for key in ("sim.image_size=100000", "detector.d_model=1000000", "collect.workers=100000",
                "train.threads=100000", "supervisor.width=1000000", "sim.clutter=1000",
                "train.batch_size=1000000000", "sim.n_train_scenes=1000000000",
                "collect.n_train_tasks=1000000000", "train.explore_per_step=17"):
        with pytest.raises(ConfigError, match=r"must (lie in|be <=)"):
            load_config(SMOKE, [key])
    assert math.isfinite(load_config(SMOKE).adapt.alpha)


@pytest.mark.parametrize(("override", "message"), [
    ("train.epochs=-1", "train.epochs and train.batch_size must be >= 1"),
    ("train.lr_detector=-1", "train learning rates must be >= 0"),
    ("train.lr_supervisor=.nan", "train.lr_supervisor is nan; it must be a finite number"),
    ("sim.image_size=100000", "sim.image_size must lie in 16..2048"),
])
def test_6_a_bad_number_writes_nothing(override: str, message: str, smoke_store: Path,
                                       smoke_detector: Path, tmp_path: Path) -> None:
    line = fails("train", "--method", "multi-frame", "-c", SMOKE,
                 *sets(smoke_store, smoke_detector, tmp_path), "--set", override, "--out",
                 tmp_path / "run")
    assert line == f"error: --set {override}: {message}" or message in line
    assert not (tmp_path / "run").exists()


# --- 7: an unfinished run says so ------------------------------------------------------------
def test_7_an_unfinished_run_is_refused_unless_allowed(smoke_store: Path, smoke_detector: Path,
                                                       tmp_path: Path) -> None:
    run = stopped_run(smoke_store, smoke_detector, tmp_path)
    before = files_of(run)
    line = fails("evaluate", "--checkpoint", run, "--store", smoke_store)
    assert f"{run} is an unfinished run (step 2 of 5, its weights not yet averaged); finish " \
        "it by rerunning its training command, or pass --allow-unfinished" in line
    assert "unfinished run" in fails("run-agent", "--checkpoint", run, "--out",
                                     tmp_path / "a.png")
    res = cli("evaluate", "--checkpoint", run, "--store", smoke_store, "--allow-unfinished",
              "--out", tmp_path / "m.json")
    assert res.exit_code == 0 and "unfinished run" in res.output
    assert json.loads((tmp_path / "m.json").read_text())["unfinished"] is True
    exported = tmp_path / "exported"  # a compact copy stays unfinished
    assert cli("export", "--checkpoint", run, "--out", exported).exit_code == 0
    assert "is an unfinished run" in fails("evaluate", "--checkpoint", exported, "--store",
                                           smoke_store)
    assert files_of(run) == before


# --- 8: a deleted unit file is rendered again ------------------------------------------------
def test_8_collect_renders_a_deleted_unit_again(smoke_store: Path, tmp_path: Path) -> None:
    store = tmp_path / "store"
    shutil.copytree(smoke_store, store)
    unit_path(store, "train", 2).unlink()
    line = fails("show", store, "--split", "train", "--index", 2, "--out", tmp_path / "s.png")
    assert "lacks train/task_00002.h5; it is damaged: rerun the `interactron collect`" in line
    res = cli("collect", "-c", SMOKE, "--out", store, "--workers", 0)
    assert res.exit_code == 0, res.output
    assert files_of(store) == files_of(smoke_store)
    assert cli("show", store, "--split", "train", "--index", 2, "--out",
               tmp_path / "s.png").exit_code == 0


def test_verify_names_what_is_damaged(smoke_store: Path, finished_run: Path,
                                      tmp_path: Path) -> None:
    res = cli("verify", smoke_store, finished_run)
    assert res.exit_code == 0 and "files match its manifest" in res.output, res.output
    run = tmp_path / "run"
    shutil.copytree(finished_run, run)
    flip(run / "state.pt", 0.7, 4)
    assert f"{run / 'state.pt'} is damaged" in fails("verify", run)


def test_a_run_is_evaluated_from_any_directory(smoke_store: Path, smoke_detector: Path,
                                               tmp_path: Path, monkeypatch) -> None:
    world = tmp_path / "world"  # a run trained with relative paths, from its directory
    shutil.copytree(smoke_store, world / "store")
    shutil.copytree(smoke_detector, world / "runs" / "detector",
                    ignore=shutil.ignore_patterns("features"))
    monkeypatch.chdir(world)
    res = cli("train", "--method", "multi-frame", "-c", SMOKE, "--set", "store=store",
              "--set", "train.detector=runs/detector", "--out", "runs/mf")
    assert res.exit_code == 0, res.output
    assert cli("evaluate", "--checkpoint", "runs/mf", "--out", "here.json").exit_code == 0
    here = json.loads((world / "here.json").read_text())
    monkeypatch.chdir(tmp_path)  # elsewhere
    run = world / "runs" / "mf"
    evaluate = ["evaluate", "--checkpoint", run, "--store", world / "store", "--out", "x.json"]
    assert cli(*evaluate).exit_code == 0
    assert json.loads((tmp_path / "x.json").read_text())["AP50"] == here["AP50"]
    meta = json.loads((run / "meta.json").read_text())  # a run recorded before
    del meta["detector_relative"]
    (run / "meta.json").write_bytes(sealed_json(meta))
    assert cli(*evaluate).exit_code == 0
    assert json.loads((tmp_path / "x.json").read_text())["AP50"] == here["AP50"]
    shutil.rmtree(world / "runs" / "detector")
    assert "was trained on the detector runs/detector, and no detector with the recorded " \
        "weights is there" in fails(*evaluate)


# --- issue 41: a command never writes over what it reads, nor into a folder of another kind --
def test_export_never_writes_over_a_run_or_its_own_input(
        smoke_store: Path, finished_run: Path, smoke_detector: Path, tmp_path: Path) -> None:
    run, det = shutil.copytree(finished_run, tmp_path / "run"), tmp_path / "det"
    shutil.copytree(smoke_detector, det, ignore=shutil.ignore_patterns("features"))
    before = {"run": files_of(run), "det": files_of(det)}
    line = fails("export", "--checkpoint", run, "--out", det)
    assert line == f"error: --out {det}: {det} holds a run; export would write a checkpoint " \
        "into it; choose another --out"
    line = fails("export", "--checkpoint", run, "--out", run)
    assert f"--out {run} is export's own input (--checkpoint {run})" in line
    assert "is export's own input (--base" in fails("export", "--checkpoint", run, "--base",
                                                    det, "--out", det / "copy")
    assert {"run": files_of(run), "det": files_of(det)} == before
    for _ in range(2):  # an exported copy is exported over again
        assert cli("export", "--checkpoint", run, "--out", tmp_path / "copy").exit_code == 0
    train = ["train", "--method", "multi-frame", "-c", SMOKE,
             *sets(smoke_store, smoke_detector, tmp_path), "--out", tmp_path / "copy"]
    assert "holds a checkpoint; train would write a run into it" in fails(*train)
    shutil.copy(run / "test_metrics.json", tmp_path / "copy")  # as reproduce copies a run
    before = files_of(tmp_path / "copy")
    res = cli(*train)  # a finished run: its metrics, nothing written
    assert res.exit_code == 0 and "AP50" in res.output and files_of(tmp_path / "copy") == before


def test_evaluate_out_is_a_file_outside_runs_stores_and_checkpoints(
        smoke_store: Path, finished_run: Path, tmp_path: Path) -> None:
    run = shutil.copytree(finished_run, tmp_path / "run")
    other = shutil.copytree(finished_run, tmp_path / "other")
    before = files_of(tmp_path)
    evaluate = ["evaluate", "--checkpoint", run, "--store", smoke_store, "--out"]
    assert f"--out {run / 'meta.json'} is evaluate's own input (--checkpoint {run})" in fails(
        *evaluate, run / "meta.json")
    assert f"--out {other / 'meta.json'}: {other} holds a run; evaluate would write its " \
        "output into it" in fails(*evaluate, other / "meta.json")
    assert f"--out {smoke_store / 'm.json'} is evaluate's own input (--store" in fails(
        *evaluate, smoke_store / "m.json")
    assert f"lies inside a run ({other})" in fails(*evaluate, other / "tb" / "m.json")
    (tmp_path / "folder").mkdir()
    assert fails(*evaluate, tmp_path / "folder") == f"error: --out {tmp_path / 'folder'} is a " \
        "folder; evaluate writes one file: give the file's name"
    assert files_of(tmp_path) == before


def test_collect_pretrain_train_and_report_keep_to_their_own_kind(
        smoke_store: Path, smoke_detector: Path, finished_run: Path, tmp_path: Path) -> None:
    run, store = finished_run, smoke_store
    before = {"run": files_of(run), "store": files_of(store)}
    assert f"--out {run}: {run} holds a run; collect would write a store into it" in fails(
        "collect", "-c", SMOKE, "--out", run, "--workers", 0)
    other = shutil.copytree(store, tmp_path / "other", ignore=shutil.ignore_patterns(".lock"))
    before["other"] = files_of(other)
    assert f"--out {other}: {other} holds a store; train would write a run into it" in fails(
        "train", "--method", "multi-frame", "-c", SMOKE,
        *sets(smoke_store, smoke_detector, tmp_path), "--out", other)
    assert f"--out {store} is train's own input (store {store})" in fails(
        "train", "--method", "multi-frame", "-c", SMOKE,
        *sets(smoke_store, smoke_detector, tmp_path), "--out", store)
    assert f"--out {store / 'det'} is pretrain's own input (--store {store})" in fails(
        "pretrain", "-c", SMOKE, "--store", store, "--out", store / "det")
    assert f"is train's own input (train.detector {smoke_detector})" in fails(
        "train", "--method", "multi-frame", "-c", SMOKE,
        *sets(smoke_store, smoke_detector, tmp_path), "--out", smoke_detector)
    assert "holds a run; report would write a report into it" in fails(
        "report", "--runs", run.parent.parent, "--out", run)
    assert f"lies inside a run ({run})" in fails("collect", "-c", SMOKE, "--out",
                                                  run / "store", "--workers", 0)
    assert {"run": files_of(run), "store": files_of(store), "other": files_of(other)} == before


def test_a_lock_file_that_is_a_link_is_refused_and_its_target_kept(smoke_store: Path,
                                                                    tmp_path: Path) -> None:
    from interactron.locks import LockError, exclusive

    outside = tmp_path / "outside.txt"
    outside.write_text("precious\n")
    store = shutil.copytree(smoke_store, tmp_path / "store",
                            ignore=shutil.ignore_patterns(".lock"))
    before = files_of(store)
    (store / ".lock").symlink_to(outside)
    line = fails("collect", "-c", SMOKE, "--out", store, "--workers", 0)
    assert line == f"error: {store / '.lock'} is a link or no plain file; delete " \
        f"{store / '.lock'} (the lock file alone) and rerun the same command"
    (store / ".lock").unlink()
    os.link(store / "manifest.json", store / ".lock")  # a hard link: the same file
    with pytest.raises(LockError, match="is a link or no plain file"), exclusive(store, "store"):
        pass
    assert outside.read_text() == "precious\n" and files_of(store) == before
    (store / ".lock").unlink()
    with exclusive(store, "store"):  # a plain lock file, made afresh
        assert (store / ".lock").read_text().startswith(f"{os.getpid()} ")


# --- issue 41: provenance ---------------------------------------------------------------------
def test_train_refuses_a_detector_whose_pretraining_is_unfinished(
        smoke_store: Path, tmp_path: Path) -> None:
    from interactron.pretrain import pretrain

    det = tmp_path / "det"
    assert pretrain(smoke_config(), smoke_store, det, max_minutes=0, progress=False) == {
        "stopped_at_step": 0}
    line = fails("train", "--method", "multi-frame", "-c", SMOKE,
                 *sets(smoke_store, det, tmp_path), "--out", tmp_path / "run")
    assert f"{det} is an unfinished run (step 0 of 12); finish it by rerunning its pretraining " \
        "command; a run trained on it would no longer match it" in line
    assert not (tmp_path / "run" / "meta.json").exists()


def test_train_refuses_a_copy_of_its_store_in_extra_stores(
        smoke_store: Path, smoke_detector: Path, tmp_path: Path) -> None:
    copy = shutil.copytree(smoke_store, tmp_path / "copy", ignore=shutil.ignore_patterns(".lock"))
    line = fails("train", "--method", "multi-frame", "-c", SMOKE,
                 *sets(smoke_store, smoke_detector, tmp_path), "--set",
                 f"train.extra_stores=[{copy}]", "--out", tmp_path / "run")
    assert f"store {copy} of train.extra_stores is a copy of store {smoke_store} (the same " \
        "content digest): its tasks would count twice" in line
    assert not (tmp_path / "run" / "meta.json").exists()


def test_train_refuses_extra_stores_of_the_same_tasks_collected_again(
        smoke_store: Path, smoke_detector: Path, tmp_path: Path) -> None:
    """The same tasks collected again differ from the store in the manifest's timing fields
    alone: their tasks, not their manifests, are compared."""
    again = shutil.copytree(smoke_store, tmp_path / "again",
                            ignore=shutil.ignore_patterns(".lock"))
    manifest = json.loads((again / "manifest.json").read_text())
    manifest["collect_seconds_last_run"] += 7.0
    (again / "manifest.json").write_bytes(sealed_json(manifest))
    line = fails("train", "--method", "multi-frame", "-c", SMOKE,
                 *sets(smoke_store, smoke_detector, tmp_path), "--set",
                 f"train.extra_stores=[{again}]", "--out", tmp_path / "run")
    assert f"store {again} of train.extra_stores holds 3 of the training tasks of store " \
        f"{smoke_store} (the same files): they would count twice" in line
    assert not (tmp_path / "run" / "meta.json").exists()


def test_a_finished_run_with_damaged_weights_says_so_instead_of_its_metrics(
        smoke_store: Path, smoke_detector: Path, finished_run: Path, tmp_path: Path) -> None:
    run, det = tmp_path / "run", tmp_path / "det"
    shutil.copytree(finished_run, run)
    shutil.copytree(smoke_detector, det, ignore=shutil.ignore_patterns("features"))
    flip(run / "model.safetensors", 0.6, 8)
    flip(det / "model.safetensors", 0.6, 8)
    before = files_of(tmp_path)
    line = fails("train", "--method", "multi-frame", "-c", SMOKE,
                 *sets(smoke_store, smoke_detector, tmp_path), "--out", run)
    assert line == f"error: {run / 'model.safetensors'} is damaged (its tensors differ from " \
        "their SHA-256); restore it from a copy, or delete the run's directory and rerun the " \
        "same command to train it again"
    line = fails("pretrain", "-c", SMOKE, "--store", smoke_store, "--out", det)
    assert f"{det / 'model.safetensors'} is damaged (its tensors differ" in line
    assert files_of(tmp_path) == before


def test_verify_says_what_it_verified(smoke_store: Path, tmp_path: Path) -> None:
    res = cli("verify", smoke_store, ROOT / "checkpoints" / "cpu" / "detector")
    store_line, shipped_line = res.output.splitlines()
    assert res.exit_code == 0 and store_line.endswith("files match its manifest"), res.output
    assert shipped_line.endswith(": model.safetensors, meta.json, config.yaml whole"), \
        shipped_line  # its weights by the SHA-256 its sealed meta.json records
    old = shutil.copytree(smoke_store, tmp_path / "old", ignore=shutil.ignore_patterns(".lock"))
    manifest = json.loads((old / "manifest.json").read_text())
    del manifest["sha256"]  # as a store collected before manifests were sealed
    (old / "manifest.json").write_text(json.dumps(manifest))
    assert f"of an older layout (written before seals: no SHA-256 of its own); upgrade it " \
        f"with `interactron migrate {old}`" in cli("verify", old).output
    assert cli("migrate", old).exit_code == 0
    assert cli("verify", old).output.strip().endswith("files match its manifest")
