"""Bad input through the command line and the Python API: one line that names the fix."""

import json
import shutil
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from interactron.cli import app
from interactron.data.collect import collect
from interactron.data.store import unit_path
from interactron.integrity import sealed_json, sha256_bytes

from .conftest import SMOKE, error_line, files_of, smoke_config, stopped_run, train_overrides
from .test_methods import tiny_method

runner = CliRunner()


def _one_error_line(args: list[str]) -> str:
    res = runner.invoke(app, [str(a) for a in args])
    errors = [ln for ln in res.output.splitlines() if ln.startswith("error:")]
    assert res.exit_code == 2 and len(errors) == 1 and "Traceback" not in res.output, (
        args, res.output)
    return errors[0]


def test_a_store_that_does_not_fit_the_run(smoke_store: Path, smoke_detector: Path,
                                           tmp_path: Path) -> None:
    # a real store at another resolution, without training tasks
    other = tmp_path / "other"
    collect(smoke_config("sim.image_size=48", "collect.n_train_tasks=0",
                         "collect.n_pretrain_frames=4", "collect.n_test_tasks=1"), other,
            workers=0, progress=False)
    sets = [x for o in train_overrides(other, smoke_detector, tmp_path) for x in ("--set", o)]
    assert "was collected with another config: collect.n_test_tasks is 1 in the store but 2 " \
        "in the config" in _one_error_line(["train", "--method", "multi-frame", "-c", SMOKE, *sets])
    assert "has 48 px frames but the checkpoint was trained at 64 px" in _one_error_line(
        ["evaluate", "--checkpoint", smoke_detector, "--store", other])
    assert "was collected with another config: collect.n_pretrain_frames is 4 in the store " \
        "but 12 in the config" in _one_error_line(["pretrain", "-c", SMOKE, "--store", other,
                                                   "--out", tmp_path / "det"])


def test_a_damaged_store(smoke_store: Path, smoke_detector: Path, tmp_path: Path) -> None:
    damaged = tmp_path / "damaged"
    shutil.copytree(smoke_store, damaged)
    manifest = (damaged / "manifest.json").read_bytes()
    unit = unit_path(damaged, "test", 1)
    unit.write_bytes(unit.read_bytes()[: unit.stat().st_size // 2])  # truncated
    line = _one_error_line(["show", damaged, "--index", "1", "--out", tmp_path / "x.png"])
    assert "task_00001.h5 is damaged" in line and \
        "rerun the `interactron collect` that made the store" in line
    res = runner.invoke(app, ["collect", "-c", str(SMOKE), "--out", str(damaged), "--workers",
                              "0"])  # as the message says: the rerun renders it again
    assert res.exit_code == 0, res.output
    assert (damaged / "manifest.json").read_bytes() == manifest
    assert unit.read_bytes() == unit_path(smoke_store, "test", 1).read_bytes()


def test_a_checkpoint_of_another_architecture_or_class_count(
        smoke_store: Path, smoke_detector: Path, tmp_path: Path) -> None:
    sets = [x for o in train_overrides(smoke_store, smoke_detector, tmp_path)
            for x in ("--set", o)]
    line = _one_error_line(["train", "--method", "multi-frame", "-c", SMOKE, *sets, "--set",
                            "detector.num_queries=4"])
    assert "was pretrained with another detector config" in line
    fewer = tmp_path / "fewer"  # a copy whose meta claims fewer classes than its weights
    shutil.copytree(smoke_detector, fewer, ignore=shutil.ignore_patterns("features"))
    meta = json.loads((fewer / "meta.json").read_text())
    (fewer / "meta.json").write_bytes(sealed_json({**meta, "categories": meta["categories"][:5]}))
    line = _one_error_line(["evaluate", "--checkpoint", fewer, "--store", smoke_store])
    assert "another class count or size" in line
    bigger = tmp_path / "bigger"  # ... and one whose config names another architecture
    shutil.copytree(smoke_detector, bigger, ignore=shutil.ignore_patterns("features"))
    cfg = (bigger / "config.yaml").read_text().replace("dec_layers: 2", "dec_layers: 3")
    (bigger / "config.yaml").write_text(cfg)  # and its meta vouching for it
    (bigger / "meta.json").write_bytes(sealed_json({**meta, "config_sha256": sha256_bytes(
        cfg.encode())}))
    line = _one_error_line(["evaluate", "--checkpoint", bigger, "--store", smoke_store])
    assert "does not fit this architecture" in line and "use the config it was trained" in line


def test_a_missing_ai2thor_build(tmp_path: Path) -> None:
    line = _one_error_line(["collect", "-c", SMOKE, "--out", tmp_path / "thor", "--set",
                            "sim.backend=thor", "--set",
                            f"sim.thor_executable={tmp_path / 'no-thor.x86_64'}"])
    assert "no-thor.x86_64' but no such file exists; point it at the AI2-THOR" in line
    try:
        import ai2thor  # noqa: F401
    except ImportError:
        line = _one_error_line(["collect", "-c", SMOKE, "--out", tmp_path / "thor2", "--set",
                                "sim.backend=thor", "--workers", "2"])
        assert 'not installed; install it with `pip install -e ".[thor]"`' in line


@pytest.mark.parametrize(("frames", "message"), [
    ([np.zeros((32, 32, 3), np.uint8)], r"frame 0 has shape \(32, 32, 3\); .*resize to 64x64"),
    ([np.zeros((64, 64, 3), np.float32)], r"frame 0 has dtype float32; frames must be uint8"),
    ([np.zeros((64, 64), np.uint8)], r"frame 0 has shape \(64, 64\)"),
    (np.zeros((64, 64, 3), np.uint8), r"one array .* pass a list of frames"),
    ([], r"got no frames"),
    ([np.zeros((64, 64, 3), np.uint8)] * 4, r"got 4 frames; this model takes at most 3"),
    (["frame.png"], r"frame 0 is a str"),
])
def test_detect_names_the_frames_it_needs(frames: object, message: str) -> None:
    method, _ = tiny_method("interactron")  # 64 px, episodes of 3 frames
    with pytest.raises(ValueError, match=message) as info:
        method.detect(frames)
    assert "\n" not in str(info.value)
    assert len(method.detect([np.zeros((64, 64, 3), np.uint8)] * 3)["scores"]) > 0


# --- the traceback cases of issue 13: each is exit 2 and one line naming the fix ------------
def _copy(src: Path, dst: Path, features: bool = False) -> Path:
    shutil.copytree(src, dst, ignore=None if features else shutil.ignore_patterns("features"))
    return dst


def _drop_dataset(store: Path) -> Path:
    import h5py

    with h5py.File(unit_path(store, "test", 0), "a") as h5:
        del h5["transitions"]
    return unit_path(store, "test", 0)


def _reseal(path: Path, **changes: object) -> None:
    data = json.loads(path.read_text())
    for dotted, value in changes.items():
        node = data
        *parents, leaf = dotted.split("__")
        for p in parents:
            node = node[p]
        node[leaf] = value
    path.write_bytes(sealed_json(data))


def _write(path: Path, data: bytes) -> Path:
    path.write_bytes(data)
    return path


def _unfinished(store: Path) -> Path:
    (store / "manifest.json").unlink()
    return store / "progress.json"


def _cache(detector: Path, store: Path) -> Path:
    from interactron.data.features import find_cache
    from interactron.data.store import Store

    folder = find_cache(detector, Store(store), "test", "float16")
    if not (folder / "meta.json").is_file():  # built by a clean evaluation first
        assert runner.invoke(app, ["evaluate", "--checkpoint", str(detector), "--store",
                                   str(store)]).exit_code == 0
    return folder


class Kit:
    """Fresh copies of the fixtures for one case, and the arguments that point at them."""

    def __init__(self, store: Path, detector: Path, run: Path, tmp: Path) -> None:
        self.tmp, self.fixture_store, self.fixture_detector = tmp, store, detector
        self.store = _copy(store, tmp / "store")
        self.det = _copy(detector, tmp / "det", features=True)
        self.run = _copy(run, tmp / "run")
        self.blocker = _write(tmp / "a_file", b"not a directory")

    def train(self, *more: object, detector: Path | None = None, out: str = "r") -> list:
        sets = train_overrides(self.store, detector or self.fixture_detector, self.tmp)
        return ["train", "--method", "multi-frame", "-c", SMOKE,
                *[x for o in sets for x in ("--set", o)], "--out", self.tmp / out, *more]

    def collect(self, *more: object) -> list:
        return ["collect", "-c", SMOKE, "--out", self.store, "--workers", 0, *more]

    def evaluate(self, checkpoint: Path, *more: object) -> list:
        return ["evaluate", "--checkpoint", checkpoint, "--store", self.store, *more]


TRACEBACK_CASES = {  # case -> (what it does to a Kit, returning the command; what the line says)
    "unit metadata gone (evaluate)": (
        lambda k: (_drop_dataset(k.store), k.evaluate(_copy(k.det, k.tmp / "d2")))[1],
        "test/task_00000.h5 is damaged (its SHA-256 differs from the manifest's)"),
    "truncated unit (show)": (
        lambda k: (_write(unit_path(k.store, "test", 1), unit_path(k.store, "test", 1)
                          .read_bytes()[:999]), ["show", k.store, "--index", 1, "--out",
                                                 k.tmp / "s.png"])[1],
        "task_00001.h5 is damaged"),
    "truncated manifest.json (collect)": (
        lambda k: (_write(k.store / "manifest.json", (k.store / "manifest.json").read_bytes()
                          [:99]), k.collect())[1], "manifest.json is damaged (not JSON"),
    "empty manifest.json (collect)": (
        lambda k: (_write(k.store / "manifest.json", b""), k.collect())[1],
        "manifest.json is damaged (empty); delete manifest.json and rerun"),
    "odd manifest.json (collect)": (
        lambda k: (_write(k.store / "manifest.json", b"[1, 2]"), k.collect())[1],
        "manifest.json is damaged (not a JSON object)"),
    "truncated progress.json (collect)": (
        lambda k: (_write(_unfinished(k.store), b'{"format_ver'), k.collect())[1],
        "progress.json is damaged (not JSON"),
    "empty progress.json (collect)": (
        lambda k: (_write(_unfinished(k.store), b""), k.collect())[1],
        "progress.json is damaged (empty); delete progress.json and rerun the same command"),
    "odd progress.json (collect)": (
        lambda k: (_write(_unfinished(k.store), b'"x"'), k.collect())[1],
        "progress.json is damaged (not a JSON object)"),
    "random model.safetensors (evaluate)": (
        lambda k: (_write(k.det / "model.safetensors", bytes(range(256)) * 20),
                   k.evaluate(k.det))[1], "model.safetensors is damaged (Error while"),
    "truncated model.safetensors (run-agent)": (
        lambda k: (_write(k.run / "model.safetensors", (k.run / "model.safetensors")
                          .read_bytes()[:5000]),
                   ["run-agent", "--checkpoint", k.run, "--out", k.tmp / "a.png"])[1],
        "model.safetensors is damaged"),
    "empty model.safetensors (export)": (
        lambda k: (_write(k.run / "model.safetensors", b""),
                   ["export", "--checkpoint", k.run, "--out", k.tmp / "e"])[1],
        "model.safetensors is damaged (Error while deserializing header"),
    "random detector weights (train)": (
        lambda k: (_write(k.det / "model.safetensors", b"\x08" + bytes(999)),
                   k.train(detector=k.det))[1], "det/model.safetensors is damaged"),
    "corrupt state.pt (resume)": (
        lambda k: (_write(stopped_run(k.store, k.fixture_detector, k.tmp / "s") / "state.pt",
                          b"garbage"), k.train(out="s/run"))[1],
        "run/state.pt is damaged (unknown header); delete it to train the run from its start"),
    "run without config.yaml (evaluate)": (
        lambda k: ((k.run / "config.yaml").unlink(), k.evaluate(k.run))[1],
        "run/config.yaml is missing"),
    "run without meta.json (evaluate)": (
        lambda k: ((k.run / "meta.json").unlink(), k.evaluate(k.run))[1],
        "run/meta.json is missing"),
    "non-UTF-8 YAML": (
        lambda k: ["collect", "-c", _write(k.tmp / "bad.yaml", b"seed: 0 # \xff\xfe\n"),
                   "--out", k.tmp / "x"], "bad.yaml: not UTF-8 text (byte 10); save it as UTF-8"),
    "malformed --set YAML": (
        lambda k: k.collect("--set", "collect.depth=[1"),
        "--set collect.depth=[1: the value is not valid YAML"),
    "alpha .nan": (lambda k: k.train("--set", "adapt.alpha=.nan"),
                   "--set adapt.alpha=.nan: adapt.alpha is nan; it must be a finite number"),
    "alpha .inf": (lambda k: k.train("--set", "adapt.alpha=.inf"), "adapt.alpha is inf"),
    "alpha 1e30": (lambda k: k.train("--set", "adapt.alpha=1e30"),
                   "--set adapt.alpha=1e30: adapt.alpha is 1e+30; it must be <= 100"),
    "checkpoint_every 0": (lambda k: k.train("--set", "train.checkpoint_every=0"),
                           "--set train.checkpoint_every=0: train.explore_per_step"),
    "log_every 0": (lambda k: k.train("--set", "train.log_every=0"),
                    "--set train.log_every=0: "),
    "threads 0": (lambda k: k.train("--set", "train.threads=0"), "--set train.threads=0: "),
    "seed -1": (lambda k: k.train("--set", "seed=-1"),
                "--set seed=-1: seed must lie in 0..2147483647"),
    "d_model not divisible by heads": (
        lambda k: k.train("--set", "detector.d_model=36", "--set", "detector.n_heads=8"),
        "--set detector.n_heads=8: detector.d_model (36) must be a multiple of 4"),
    "image_size 100000 (collect)": (
        lambda k: k.collect("--set", "sim.image_size=100000"),
        "--set sim.image_size=100000: sim.image_size must lie in 16..2048"),
    "evaluate --out under a file": (
        lambda k: k.evaluate(k.det, "--out", k.blocker / "m.json"),
        "cannot write to"),
    "run-agent --out under a file": (
        lambda k: ["run-agent", "--checkpoint", k.run, "--out", k.blocker / "a.png"],
        "cannot write to"),
    "export --out under a file": (
        lambda k: ["export", "--checkpoint", k.run, "--out", k.blocker / "e"],
        "cannot write to"),
    "store of another depth (train)": (
        lambda k: (_reseal(k.store / "manifest.json", identity__collect__depth=3),
                   k.train())[1],
        "was collected with another config: collect.depth is 3 in the store but 2"),
    "truncated memory.npy (evaluate)": (
        lambda k: (_write(_cache(k.det, k.fixture_store) / "memory.npy", b"\x93NUMPY"),
                   ["evaluate", "--checkpoint", k.det, "--store", k.fixture_store])[1],
        "memory.npy is missing or damaged (its SHA-256 differs from meta.json's); delete"),
    "--method bogus (evaluate)": (
        lambda k: k.evaluate(k.run, "--method", "bogus"),
        "--method bogus is no method; choose one of single-frame"),
    "unknown --set key (train)": (
        lambda k: k.train("--set", "train.bogus=1"), "--set train.bogus=1: unknown key"),
    # issue 41: evaluate's --set goes through the validator train's does
    **{f"evaluate --set {value}": (lambda k, v=value: k.evaluate(k.run, "--set", v), message)
       for value, message in (
           ("adapt.alpha=nan", "--set adapt.alpha=nan: adapt.alpha is nan; it must be a finite "
                               "number"),
           ("adapt.alpha=inf", "--set adapt.alpha=inf: adapt.alpha is inf; it must be a finite"),
           ("adapt.alpha=abc", "--set adapt.alpha=abc: 'adapt.alpha' must be float, got str"),
           ("adapt.alpha=[1,2]", "--set adapt.alpha=[1,2]: 'adapt.alpha' must be float, got "
                                 "list [1, 2]"),
           ("adapt.at_test=1", "--set adapt.at_test=1: 'adapt.at_test' must be bool, got int 1"),
           ("adapt.at_test=maybe", "--set adapt.at_test=maybe: 'adapt.at_test' must be bool, "
                                   "got str 'maybe'"),
           ("adapt.alpha=-1", "--set adapt.alpha=-1: adapt.alpha must be >= 0"),
           ("adapt.alpha=1e30", "--set adapt.alpha=1e30: adapt.alpha is 1e+30; it must be <= "
                                "100"),
           ("options.inner_clip=-1", "--set options.inner_clip=-1: options.inner_clip and "
                                     "options.view_prior must be >= 0"))},
    "show --out without .png": (
        lambda k: ["show", k.store, "--out", k.tmp / "sheet"],
        "sheet is no PNG file name; give one that ends in .png"),
    "run-agent --out without .png": (
        lambda k: ["run-agent", "--checkpoint", k.run, "--out", k.tmp / "agent.jpg"],
        "agent.jpg is no PNG file name; give one that ends in .png"),
    # issue 52, part 3: messages that say what is true
    "evaluate --store RUN": (
        lambda k: ["evaluate", "--checkpoint", k.det, "--store", k.run],
        "run is no store: it holds meta.json, model.safetensors, state.pt (a run, a "
        "checkpoint or a feature cache); pass the folder of a store"),
    "merge-stores of a complete store": (
        lambda k: ["merge-stores", k.tmp / "m", k.store],
        "is a complete store, not a shard of a collection"),
    "evaluate --out name too long": (
        lambda k: k.evaluate(k.det, "--out", k.tmp / ("x" * 250 + ".json")),
        "its name is too long for the file system (with the hidden temporary written beside "
        "it); choose a shorter name"),
}


@pytest.mark.parametrize("case", list(TRACEBACK_CASES))
def test_no_traceback_for_bad_input(case: str, smoke_store: Path, smoke_detector: Path,
                                    finished_run: Path, tmp_path: Path) -> None:
    setup, message = TRACEBACK_CASES[case]
    kit = Kit(smoke_store, smoke_detector, finished_run, tmp_path)
    args = setup(kit)
    written = {name: files_of(d) for name, d in (("store", kit.store), ("det", kit.det),
                                                  ("run", kit.run))}
    res = runner.invoke(app, [str(a) for a in args])
    line = error_line(res.exit_code, res.stderr, res.output)
    assert message in line, line
    for name, d in (("store", kit.store), ("det", kit.det), ("run", kit.run)):
        assert files_of(d) == written[name], f"{case}: {name} changed"


def test_evaluate_refuses_an_out_name_too_long_before_any_work(
        smoke_store: Path, smoke_detector: Path, tmp_path: Path) -> None:
    """Refused before the feature cache (the first work) is built."""
    det = _copy(smoke_detector, tmp_path / "det")
    _one_error_line(["evaluate", "--checkpoint", det, "--store", smoke_store, "--out",
                     tmp_path / ("x" * 250 + ".json")])
    assert not (det / "features").exists()


def test_train_refuses_a_batch_larger_than_its_tasks_before_any_work(
        smoke_store: Path, smoke_detector: Path, tmp_path: Path) -> None:
    """Refused before the feature cache (the first work) is built."""
    det = _copy(smoke_detector, tmp_path / "det")
    sets = [x for o in train_overrides(smoke_store, det, tmp_path) for x in ("--set", o)]
    assert "train.batch_size 4 is larger than the 3 training tasks" in _one_error_line(
        ["train", "--method", "multi-frame", "-c", SMOKE, *sets, "--set", "train.batch_size=4",
         "--out", tmp_path / "run"])
    assert not (det / "features").exists() and not (tmp_path / "run" / "meta.json").exists()


def test_pretrain_refuses_a_batch_larger_than_its_frames_before_any_step(
        smoke_store: Path, tmp_path: Path) -> None:
    """A batch larger than the store's pretraining frames would repeat them: refused by
    pretrain, which knows them (a config alone does not: an imported store sets its own)."""
    assert "pretrain.batch_size (13) is more than the 12 pretraining frames" in _one_error_line(
        ["pretrain", "-c", SMOKE, "--set", f"store={smoke_store}", "--set",
         "pretrain.batch_size=13", "--out", tmp_path / "det"])
    assert not (tmp_path / "det" / "meta.json").exists()


def test_load_method_checks_adapt_values_as_a_config_does(finished_run: Path) -> None:
    from interactron.config import ConfigError
    from interactron.methods import load_method

    for values, message in (({"alpha": "abc"}, "'adapt.alpha' must be float, got str 'abc'"),
                            ({"at_test": "maybe"}, "'adapt.at_test' must be bool"),
                            ({"alpha": float("nan")}, "adapt.alpha is nan"),
                            ({"bogus": 1}, "unknown key 'adapt.bogus'")):
        with pytest.raises(ConfigError, match=message):
            load_method(finished_run, values={"adapt": values})
    assert load_method(finished_run, values={"adapt": {"alpha": 1}}).cfg.adapt.alpha == 1.0


def test_a_score_that_is_no_number_is_one_line_naming_it(
        finished_run: Path, smoke_store: Path, tmp_path: Path,
        monkeypatch: pytest.MonkeyPatch) -> None:
    """A detector that diverged (a step in range, but too large for it) scores NaN: one line
    naming the value and what to lower, not faster-coco-eval's traceback."""
    import torch

    import interactron.evaluation as evaluation

    real = evaluation.to_coco_results

    def diverged(dets: list[dict], ids: list[int]) -> list[dict]:
        return real([{**d, "scores": torch.full_like(d["scores"], float("nan"))}
                     for d in dets], ids)

    monkeypatch.setattr(evaluation, "to_coco_results", diverged)
    line = _one_error_line(["evaluate", "--checkpoint", finished_run, "--store", smoke_store,
                            "--out", tmp_path / "e"])
    assert "detection scores are nan" in line and "adapt.alpha" in line


def test_a_config_of_another_version_names_a_fix_that_works(tmp_path: Path) -> None:
    """version 1 (the layout without a version key, written out) is what migrate upgrades;
    a later version is a newer interactron's, which migrate cannot make older."""
    from interactron.config import CONFIG_VERSION, ConfigError, load_config
    from interactron.migrate import migrate

    old, new = tmp_path / "old.yaml", tmp_path / "new.yaml"
    old.write_text(f"extends: {SMOKE}\nversion: 1\nseed: 3\n")
    new.write_text(f"extends: {SMOKE}\nversion: {CONFIG_VERSION + 1}\n")
    with pytest.raises(ConfigError, match="interactron migrate"):
        load_config(old)
    assert migrate(old) == [old] and load_config(old).seed == 3
    with pytest.raises(ConfigError, match="newer interactron") as err:
        load_config(new)
    assert "migrate" not in str(err.value)


def test_an_unreadable_input_is_not_called_an_output(tmp_path: Path) -> None:
    from interactron.cli import _os_message

    given = tmp_path / "store" / "manifest.json"
    given.parent.mkdir()
    given.write_text("{}")
    line = _os_message(PermissionError(13, "Permission denied", str(given)),
                       tmp_path / "runs" / "evaluate")
    assert line.startswith(f"cannot read {given} (Permission denied)") and "write" not in line
    made = tmp_path / "runs" / "evaluate" / ".m.json.1.tmp"
    assert "cannot write to" in _os_message(PermissionError(13, "Permission denied", str(made)),
                                            tmp_path / "runs" / "evaluate")


def test_a_damaged_detector_of_a_run_is_called_damaged(
        smoke_detector: Path, finished_run: Path, tmp_path: Path) -> None:
    from interactron.checkpoint import CheckpointError, detector_of
    from interactron.integrity import read_json

    det, run = _copy(smoke_detector, tmp_path / "det"), _copy(finished_run, tmp_path / "run")
    meta = read_json(run / "meta.json", "")
    meta = {k: v for k, v in meta.items() if k != "detector_relative"}
    (run / "meta.json").write_bytes(sealed_json({**meta, "detector": str(det)}))
    assert detector_of(run) == det
    weights = bytearray((det / "model.safetensors").read_bytes())
    weights[-3] ^= 0xFF
    (det / "model.safetensors").write_bytes(bytes(weights))
    with pytest.raises(CheckpointError, match=r"model\.safetensors is damaged"):
        detector_of(run)


def test_train_names_the_config_key_that_chose_its_out(
        finished_run: Path, smoke_store: Path, smoke_detector: Path, tmp_path: Path) -> None:
    """After `export --out DIR`, train.out=DIR puts the run inside a checkpoint: the line
    names train.out, the --out never given is not blamed."""
    exported = tmp_path / "exported"
    assert runner.invoke(app, ["export", "--checkpoint", str(finished_run), "--out",
                               str(exported)]).exit_code == 0
    sets = [x for o in train_overrides(smoke_store, smoke_detector, exported)
            for x in ("--set", o)]
    line = _one_error_line(["train", "--method", "multi-frame", "-c", SMOKE, *sets])
    assert "lies inside a checkpoint" in line and "train.out" in line and "--out" not in line
