"""One evaluation pipeline: feature caches keyed by the store's content and kept out of shipped
folders, a store's test tasks checked against the checkpoint's config, stages side by side."""

import ast
import json
import shutil
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from interactron import cache_home
from interactron.checkpoint import SHIPPED, detector_of, load_detector
from interactron.cli import app
from interactron.data.collect import collect
from interactron.data.features import build_cache, cache_root, find_cache
from interactron.data.store import Store
from interactron.evaluation import evaluate_checkpoint
from interactron.integrity import sha256

from .conftest import ROOT, smoke_config

SRC = ROOT / "src" / "interactron"


def _other_store(root: Path, *overrides: str) -> Path:
    """A small store of the smoke config but for ``overrides`` (no training tasks)."""
    collect(smoke_config("collect.n_train_tasks=0", "collect.n_pretrain_frames=4", *overrides),
            root, workers=0, progress=False)
    return root


def test_caches_of_two_stores_of_one_name_live_side_by_side(smoke_store: Path,
                                                             smoke_detector: Path,
                                                             tmp_path: Path) -> None:
    detector = tmp_path / "detector"
    shutil.copytree(smoke_detector, detector, ignore=shutil.ignore_patterns("features"))
    det = load_detector(detector)[0]
    other = Store(_other_store(tmp_path / "elsewhere" / smoke_store.name,
                               "collect.n_test_tasks=1"))
    mine = Store(smoke_store)
    assert other.root.name == mine.root.name and other.digest != mine.digest
    a = build_cache(det, detector, mine, "test", "float32", progress=False)
    b = build_cache(det, detector, other, "test", "float32", progress=False)
    assert a.dir != b.dir and a.num_tasks == 2 and b.num_tasks == 1
    stamp = (a.dir / "meta.json").stat().st_mtime_ns
    again = build_cache(det, detector, mine, "test", "float32", progress=False)
    assert again.dir == a.dir and (a.dir / "meta.json").stat().st_mtime_ns == stamp, \
        "the other store's cache must not evict this one"
    # a cache under the store's folder name alone (an older layout, before the key) is never
    # read: the keyed one is built again
    legacy = detector / "features" / mine.root.name / "test"
    shutil.rmtree(b.dir.parent)
    legacy.parent.mkdir()
    a.dir.rename(legacy)
    assert find_cache(detector, mine, "test", "float32") == a.dir
    assert build_cache(det, detector, mine, "test", "float32", progress=False).dir == a.dir


def test_a_copy_of_a_detector_reads_the_user_cache_of_the_same_weights(
        smoke_store: Path, smoke_detector: Path, tmp_path: Path,
        monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("INTERACTRON_CACHE", str(tmp_path / "home"))
    store, det = Store(smoke_store), load_detector(smoke_detector)[0]
    built = build_cache(det, smoke_detector, store, "test", "float32", progress=False)
    shipped_like = cache_home() / "features" / sha256(smoke_detector / "model.safetensors")[:16]
    shipped_like.mkdir(parents=True)
    shutil.copytree(built.dir.parent, shipped_like / built.dir.parent.name)
    copy = tmp_path / "study" / "detector"
    shutil.copytree(smoke_detector, copy, ignore=shutil.ignore_patterns("features"))
    found = find_cache(copy, store, "test", "float32")
    assert found.is_relative_to(shipped_like), found
    assert build_cache(det, copy, store, "test", "float32", progress=False).dir == found
    assert not (copy / "features").exists(), "a copy must not rebuild what it can read"
    assert find_cache(copy, store, "test", "float16").is_relative_to(copy)  # other dtype


def test_a_shipped_detector_keeps_its_folder_as_shipped() -> None:
    shipped = SHIPPED / "cpu" / "detector"
    digest = sha256(shipped / "model.safetensors")
    assert cache_root(shipped) == cache_home() / "features" / digest[:16]
    assert detector_of(SHIPPED / "cpu" / "interactron").resolve() == shipped.resolve()
    assert detector_of(shipped) == shipped


def test_evaluate_refuses_a_store_of_other_test_tasks(smoke_store: Path, smoke_detector: Path,
                                                      tmp_path: Path) -> None:
    other = _other_store(tmp_path / "fewer", "collect.n_test_tasks=1")
    res = CliRunner().invoke(app, ["evaluate", "--checkpoint", str(smoke_detector), "--store",
                                   str(other)])
    assert res.exit_code == 2, res.output
    line = res.output.strip()
    assert "holds other test tasks than the checkpoint's config: collect.n_test_tasks is 1 in " \
        "the store but 2 in the config" in line and "\n" not in line
    # the same tasks in the other appearance domain (the transfer evaluation) are accepted
    alt = _other_store(tmp_path / "alt", "sim.domain=alt")
    out = tmp_path / "alt.json"
    res = CliRunner().invoke(app, ["evaluate", "--checkpoint", str(smoke_detector), "--store",
                                   str(alt), "--out", str(out)])
    assert res.exit_code == 0, res.output
    assert 0 <= json.loads(out.read_text())["AP50"] <= 1


def _imports(path: Path) -> set[str]:
    """The interactron modules ``path`` imports (anywhere in it, lazily or not)."""
    found = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.ImportFrom) and node.module:
            found.add(node.module)
        elif isinstance(node, ast.Import):
            found.update(a.name for a in node.names)
    return {m for m in found if m.startswith("interactron")}


def test_the_stages_stand_side_by_side() -> None:
    stages = ("pretrain", "train", "evaluate", "report", "agent")
    for stage in stages:
        others = {f"interactron.{s}" for s in stages if s != stage}
        assert not _imports(SRC / f"{stage}.py") & others, stage
    below = [*SRC.glob("methods/*.py"), *SRC.glob("models/**/*.py"), *SRC.glob("data/*.py"),
             SRC / "coco.py", SRC / "evaluation.py", SRC / "trainer.py"]
    for path in below:  # the layers below know nothing of the stages or of processes
        assert not _imports(path) & {f"interactron.{s}" for s in (*stages, "reproduce", "cli",
                                                                  "distributed")}, path


def test_models_know_only_torch_and_no_module_imports_itself_in_a_circle() -> None:
    """models/ imports none of checkpoints, data formats or stages (the config aside); and the
    module graph of every import (lazy ones too) has no circle."""
    for path in SRC.glob("models/**/*.py"):
        outside = {m for m in _imports(path) if not m.startswith("interactron.models")}
        assert outside <= {"interactron.config"}, path
    modules = {".".join(p.relative_to(SRC.parent).with_suffix("").parts).removesuffix(
        ".__init__"): p for p in SRC.rglob("*.py")}

    def module_of(name: str) -> str:  # `from interactron import train`: the module train
        return name if name in modules else module_of(name.rpartition(".")[0])

    def targets(path: Path) -> set[str]:  # what it imports: modules and names in them
        nodes = [n for n in ast.walk(ast.parse(path.read_text()))
                 if isinstance(n, ast.ImportFrom | ast.Import)]
        names = {f"{n.module}.{a.name}" if isinstance(n, ast.ImportFrom) else a.name
                 for n in nodes for a in n.names}
        return {module_of(i) for i in names if i.startswith("interactron")}

    graph = {m: targets(p) - {m} for m, p in modules.items()}
    done: set[str] = set()

    def visit(m: str, path: tuple[str, ...]) -> None:
        assert m not in path, f"import circle: {' -> '.join((*path[path.index(m):], m))}"
        if m not in done:
            for n in graph[m]:
                visit(n, (*path, m))
            done.add(m)

    for m in graph:
        visit(m, ())


def test_no_train_at_test_needs_a_method_that_adapts_on_a_learned_loss(
        finished_run: Path, smoke_store: Path) -> None:
    """adapt.at_test false switches off Interactron's step; a multi-frame model has none."""
    from interactron.checkpoint import CheckpointError
    from interactron.evaluation import open_checkpoint

    with pytest.raises(CheckpointError, match=r"needs an Interactron model; .* holds a multi"):
        open_checkpoint(finished_run, smoke_store, values={"adapt": {"at_test": False}})


@pytest.mark.parametrize("name", ["multi-frame", "interactron"])
def test_methods_hold_no_process_group(name: str) -> None:
    text = (SRC / "methods" / f"{name.replace('-', '_')}.py").read_text()
    assert "distributed" not in text and "all_gather" not in text


def test_evaluate_against_reports_the_paired_gain(smoke_store: Path, smoke_detector: Path,
                                                  finished_run: Path, tmp_path: Path) -> None:
    """--against scores a second checkpoint on the same tasks: its gain is the difference of
    the two APs, inside its own interval, and a checkpoint against itself gains exactly 0."""
    out = tmp_path / "vs.json"
    res = CliRunner().invoke(app, ["evaluate", "--checkpoint", str(finished_run), "--store",
                                   str(smoke_store), "--against", str(smoke_detector),
                                   "--out", str(out)])
    assert res.exit_code == 0, res.output
    assert "gain over single-frame" in res.output and "AP50" in res.output
    ours = json.loads(out.read_text())
    theirs = evaluate_checkpoint(smoke_detector, smoke_store)
    for k in ("AP", "AP50", "AP75"):
        g = ours["against"]["gain"][k]
        assert g["gain"] == pytest.approx(ours[k] - theirs[k], abs=1e-9)
        assert g["lo"] <= g["gain"] <= g["hi"]
    res = CliRunner().invoke(app, ["evaluate", "--checkpoint", str(smoke_detector), "--store",
                                   str(smoke_store), "--against", str(smoke_detector),
                                   "--out", str(out)])
    assert res.exit_code == 0, res.output
    same = json.loads(out.read_text())["against"]["gain"]
    assert all(same[k] == {"gain": 0.0, "lo": 0.0, "hi": 0.0} for k in same)


def test_evaluate_set_overrides_a_test_time_value_and_refuses_others(
        smoke_store: Path, smoke_detector: Path, tmp_path: Path) -> None:
    """--set tent.lr=0 makes TENT the frozen detector (its gain is exactly 0, and the
    JSON records the override); a training key, an unknown adapt or options key or a value
    out of range is one error line."""
    out = tmp_path / "tent0.json"
    res = CliRunner().invoke(app, ["evaluate", "--checkpoint", str(smoke_detector), "--store",
                                   str(smoke_store), "--method", "tent", "--set",
                                   "tent.lr=0", "--against", str(smoke_detector),
                                   "--out", str(out)])
    assert res.exit_code == 0, res.output
    written = json.loads(out.read_text())
    assert written["tent"] == {"lr": 0}
    assert all(g["gain"] == 0 for g in written["against"]["gain"].values())
    for bad, says in (("train.epochs=2", "only test-time values"),
                      ("adapt.nothing=1", "adapt has no key 'nothing'"),
                      ("options.nothing=1", "options has no key 'nothing'"),
                      ("options.view_prior=-1", "options.view_prior must be >= 0")):
        res = CliRunner().invoke(app, ["evaluate", "--checkpoint", str(smoke_detector),
                                       "--set", bad])
        assert res.exit_code == 2 and says in res.output, res.output
        assert len(res.output.strip().splitlines()) == 1, res.output


def test_evaluate_against_method_scores_a_test_time_peer_around_the_checkpoint(
        smoke_store: Path, smoke_detector: Path, tmp_path: Path) -> None:
    """--against-method: the view teacher against itself gains exactly 0, and against the
    frozen detector its gain is the difference of the two APs; without --against it is one
    error line."""
    out = tmp_path / "vt.json"
    base = ["evaluate", "--checkpoint", str(smoke_detector), "--store", str(smoke_store),
            "--method", "view-teacher", "--out", str(out)]
    res = CliRunner().invoke(app, [*base, "--against", str(smoke_detector),
                                   "--against-method", "view-teacher"])
    assert res.exit_code == 0, res.output
    assert "gain over view-teacher" in res.output
    same = json.loads(out.read_text())["against"]["gain"]
    assert all(same[k] == {"gain": 0.0, "lo": 0.0, "hi": 0.0} for k in same)
    res = CliRunner().invoke(app, [*base, "--against", str(smoke_detector)])
    ours, frozen = json.loads(out.read_text()), evaluate_checkpoint(smoke_detector, smoke_store)
    assert ours["against"]["method"] == "single-frame"
    assert ours["against"]["gain"]["AP"]["gain"] == pytest.approx(ours["AP"] - frozen["AP"],
                                                                  abs=1e-9)
    res = CliRunner().invoke(app, [*base, "--against-method", "view-teacher"])
    assert res.exit_code == 2 and "--against-method needs --against" in res.output
    assert len(res.output.strip().splitlines()) == 1, res.output


def test_a_killed_cache_build_resumes_where_it_stopped_with_the_same_bytes(
        smoke_store: Path, smoke_detector: Path, tmp_path: Path,
        monkeypatch: pytest.MonkeyPatch) -> None:
    from interactron.data import features

    store, det = Store(smoke_store), load_detector(smoke_detector)[0]
    encode, calls = det.encode, []

    def counted(images):  # one call a batch, and one probe a build
        calls.append(len(images))
        if kill_after and len(calls) > kill_after:
            raise KeyboardInterrupt  # the build dies between two batches
        return encode(images)

    monkeypatch.setattr(det, "encode", counted)
    monkeypatch.setattr(features, "CHECKPOINT_SECONDS", 0.0)  # a checkpoint after every batch
    detectors = {}
    for name in ("whole", "killed"):
        detectors[name] = tmp_path / name
        shutil.copytree(smoke_detector, detectors[name], ignore=shutil.ignore_patterns("features"))
    kill_after = 0
    whole = build_cache(det, detectors["whole"], store, "train", "float32", batch_size=4,
                        progress=False)
    batches = len(calls) - 1
    assert batches >= 4, "the store must fill several batches"
    calls.clear()
    kill_after = 1 + batches // 2  # the probe, then half the batches
    with pytest.raises(KeyboardInterrupt):
        build_cache(det, detectors["killed"], store, "train", "float32", batch_size=4,
                    progress=False)
    partial = find_cache(detectors["killed"], store, "train", "float32")
    assert (partial.with_name(partial.name + ".partial") / features.PROGRESS).is_file()
    calls.clear()
    kill_after = 0
    resumed = build_cache(det, detectors["killed"], store, "train", "float32", batch_size=4,
                          progress=False)
    assert len(calls) - 1 == batches - batches // 2, "only the batches not yet on disk"
    assert resumed.meta["files"] == whole.meta["files"], "the bytes of an uninterrupted build"
    assert not (resumed.dir / features.PROGRESS).exists()
    # a checkpoint of another build (here another batch size) is not resumed from
    shutil.rmtree(resumed.dir)
    kill_after = 1 + batches // 2
    with pytest.raises(KeyboardInterrupt):
        build_cache(det, detectors["killed"], store, "train", "float32", batch_size=4,
                    progress=False)
    calls.clear()
    kill_after = 0
    again = build_cache(det, detectors["killed"], store, "train", "float32", batch_size=8,
                        progress=False)
    assert len(calls) - 1 == -(-sum(store.task("train", t).num_states
                                   for t in range(store.num_tasks("train"))) // 8)
    for name in ("boxes.npy", "labels.npy", "transitions.npy", "state_offsets.npy"):
        assert again.meta["files"][name] == whole.meta["files"][name], name
    np.testing.assert_allclose(np.load(again.dir / "memory.npy"),
                               np.load(whole.dir / "memory.npy"), rtol=1e-4, atol=1e-5)
