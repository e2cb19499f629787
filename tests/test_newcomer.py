"""What a newcomer meets first: the quick evaluation store, the README's examples, the agent's
picture, and commands that say what they did."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
from typer.testing import CliRunner

from interactron.cli import app

from .conftest import ROOT, SMOKE

runner = CliRunner()


def _one_line(result) -> str:
    """The one error line of a refused command (exit 2, no traceback)."""
    lines = [ln for ln in result.output.splitlines() if ln.strip()]
    assert result.exit_code == 2 and len(lines) == 1, result.output
    assert result.exception is None or isinstance(result.exception, SystemExit), result.output
    return lines[0]


def _flat(text: str) -> str:
    """``text`` with rich's wrapping and table borders folded into single spaces."""
    return " ".join(text.replace("│", " ").split())


@pytest.fixture(scope="module")
def test_only_store(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The smoke preset's test tasks alone, as `collect --test-only` writes them by default."""
    import os

    cwd = tmp_path_factory.mktemp("fresh")
    here = Path.cwd()
    os.chdir(cwd)
    try:
        result = runner.invoke(app, ["collect", "-c", str(SMOKE), "--test-only",
                                     "--workers", "0"])
    finally:
        os.chdir(here)
    assert result.exit_code == 0, result.output
    assert "store data/smoke-test: 0 pretraining frames, 0 train / 2 test tasks" in result.output
    return cwd / "data" / "smoke-test"


def test_test_only_store_evaluates_a_checkpoint(test_only_store: Path, smoke_detector: Path,
                                                smoke_store: Path) -> None:
    manifest = json.loads((test_only_store / "manifest.json").read_text())
    assert not list(test_only_store.glob("pretrain/*")) and not list(
        test_only_store.glob("train/*"))
    assert manifest["counts"]["test_tasks"] == 2
    metrics = {}
    for store in (test_only_store, smoke_store):  # the same tasks: the same numbers
        out = test_only_store.parent / f"{store.name}.json"
        result = runner.invoke(app, ["evaluate", "--checkpoint", str(smoke_detector), "--store",
                                     str(store), "--out", str(out)])
        assert result.exit_code == 0, result.output
        assert "single-frame (test, frame 0)" in _flat(result.output)
        metrics[store] = {k: v for k, v in json.loads(out.read_text()).items()
                          if k.startswith("AP")}
    assert metrics[test_only_store] == metrics[smoke_store]


def test_test_only_keeps_its_counts(tmp_path: Path) -> None:
    result = runner.invoke(app, ["collect", "-c", str(SMOKE), "--test-only", "--out",
                                 str(tmp_path / "s"), "--set", "collect.n_train_tasks=5"])
    assert "--test-only sets collect.n_pretrain_frames and collect.n_train_tasks to 0" in (
        _one_line(result))
    assert not (tmp_path / "s").exists()


def test_fewer_test_tasks_suggest_test_only_not_other_scenes(
        smoke_detector: Path, tmp_path: Path) -> None:
    small = tmp_path / "one"
    result = runner.invoke(app, ["collect", "-c", str(SMOKE), "--test-only", "--out",
                                 str(small), "--workers", "0", "--set",
                                 "collect.n_test_tasks=1"])
    assert result.exit_code == 0, result.output
    line = _one_line(runner.invoke(app, ["evaluate", "--checkpoint", str(smoke_detector),
                                         "--store", str(small)]))
    assert "collect --test-only" in line and "--other-scenes" not in line, line
    # the same scenes are no other scenes: refused, not titled as the test split
    line = _one_line(runner.invoke(app, ["evaluate", "--checkpoint", str(smoke_detector),
                                         "--store", str(small), "--other-scenes"]))
    assert "own test scenes (3..4)" in line and "drop --other-scenes" in line, line


def test_other_scenes_title_names_the_store(smoke_detector: Path, tmp_path: Path,
                                           monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.chdir(tmp_path)  # a short store path: the title is not folded mid-word
    other = Path("val")
    result = runner.invoke(app, ["collect", "-c", str(SMOKE), "--test-only", "--out",
                                 str(other), "--workers", "0", "--set", "sim.n_train_scenes=5"])
    assert result.exit_code == 0, result.output
    result = runner.invoke(app, ["evaluate", "--checkpoint", str(smoke_detector), "--store",
                                 str(other), "--other-scenes"])
    assert result.exit_code == 0, result.output
    title = _flat(result.output)
    assert f"single-frame (test split of {other}, other scenes, frame 0)" in title, title


def test_report_scores_exported_runs(finished_run: Path, smoke_detector: Path,
                                     smoke_store: Path, tmp_path: Path) -> None:
    runs = tmp_path / "shipped"  # laid out as checkpoints/cpu: METHOD/ holds the copy itself
    for source, name in ((smoke_detector, "detector"), (finished_run, "multi-frame")):
        result = runner.invoke(app, ["export", "--checkpoint", str(source), "--out",
                                     str(runs / name)])
        assert result.exit_code == 0, result.output
    result = runner.invoke(app, ["report", "--runs", str(runs), "--store", str(smoke_store),
                                 "--out", str(tmp_path / "report")])
    assert result.exit_code == 0, result.output
    summary = json.loads((tmp_path / "report" / "results.json").read_text())["summary"]
    assert set(summary) == {"single-frame", "multi-frame"}
    stored = json.loads((finished_run / "test_metrics.json").read_text())
    assert summary["multi-frame"]["AP50"] == pytest.approx(stored["AP50"], abs=1e-3)
    text = (tmp_path / "report" / "results.md").read_text()  # exported runs keep no log
    assert "No learning curves" in text and not (tmp_path / "report" / "curves.png").exists()


def test_thor_without_its_unity_build_leaves_nothing(tmp_path: Path,
                                                     monkeypatch: pytest.MonkeyPatch) -> None:
    import sys
    import types

    class Controller:  # ai2thor installed, its Unity build neither here nor downloadable
        def __init__(self, **_: object) -> None:
            raise ValueError("Invalid commit_id: 5e4348 - no build exists for arch=Linux "
                             "platforms=Linux64")

    package, controller = types.ModuleType("ai2thor"), types.ModuleType("ai2thor.controller")
    controller.Controller = Controller  # type: ignore[attr-defined]
    package.controller = controller  # type: ignore[attr-defined]
    monkeypatch.setitem(sys.modules, "ai2thor", package)
    monkeypatch.setitem(sys.modules, "ai2thor.controller", controller)
    for workers in ("0", "2"):
        out = tmp_path / f"thor{workers}"
        line = _one_line(runner.invoke(app, ["collect", "-c", str(ROOT / "configs/thor.yaml"),
                                             "--out", str(out), "--workers", workers]))
        assert "AI2-THOR is installed but its Unity simulator is not" in line, line
        assert "commit_id" not in line
        assert not out.exists()


def test_every_dependency_is_pinned() -> None:
    import tomllib

    project = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]
    deps = [*project["dependencies"],
            *(d for extra in project["optional-dependencies"].values() for d in extra)]
    assert "ai2thor==5.0.0" in deps
    assert [d for d in deps if "==" not in d] == []


def _bench(*args: str):
    import os
    import subprocess
    import sys

    env = {**os.environ, "PYTHONPATH": str(ROOT / "src")}
    return subprocess.run([sys.executable, str(ROOT / "benchmarks" / "device_smoke.py"), *args],
                          capture_output=True, text=True, env=env, timeout=120)


def test_device_smoke_help_is_whole() -> None:
    res = _bench("--help")
    assert res.returncode == 0, res.stderr
    text = " ".join(res.stdout.split())
    assert "latency at the paper preset next to the CPU preset, and whether bfloat16 autocast " \
           "is safe for the step." in text
    assert "--device cuda # on a GPU machine" in text


@pytest.mark.skipif(__import__("torch").cuda.is_available(), reason="a GPU is visible")
def test_device_smoke_without_a_gpu_says_so_in_one_line() -> None:
    res = _bench("--device", "cuda")
    lines = res.stderr.strip().splitlines()
    assert res.returncode == 2 and len(lines) == 1, res.stderr
    assert "--device cuda, but torch" in lines[0] and "--device cpu" in lines[0]


def test_show_trajectory_has_its_own_picture_and_marks_blocked_moves(
        smoke_store: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    from interactron.data.store import Store

    st = Store(smoke_store)
    # a walk ending in a blocked move: the first one a stored tree holds, breadth first
    split, index, walk = next(
        (split, i, [*_path_to(task, s), a]) for split in ("test", "train")
        for i in range(st.num_tasks(split)) for task in [st.task(split, i)]
        for s in range(task.num_states) for a in range(4)
        if task.transitions[s, a] >= 0 and not task.success[s, a])
    monkeypatch.chdir(tmp_path)
    where = ["--split", split, "--index", str(index)]
    plain = runner.invoke(app, ["show", str(smoke_store), *where])
    along = runner.invoke(app, ["show", str(smoke_store), *where, "--trajectory",
                                ",".join(map(str, walk))])
    assert plain.exit_code == 0 and along.exit_code == 0, plain.output + along.output
    stem = f"runs/show/smoke_{split}_{index}"
    name = f"{stem}_t{'-'.join(map(str, walk))}.png"
    assert f"wrote {name}" in along.output and (tmp_path / name).is_file()
    assert (tmp_path / f"{stem}.png").is_file()  # not written over
    assert along.output.splitlines()[0].endswith("(blocked)"), along.output


def _path_to(task, state: int) -> list[int]:
    """The actions from the start to ``state`` in ``task``'s tree (breadth first)."""
    paths = {0: []}
    for s in range(task.num_states):
        for a in range(4):
            nxt = int(task.transitions[s, a])
            if s in paths and nxt >= 0 and nxt not in paths:
                paths[nxt] = [*paths[s], a]
    return paths[state]


def test_rerun_of_a_finished_run_says_so(smoke_store: Path, smoke_detector: Path,
                                         finished_run: Path) -> None:
    from .conftest import train_overrides

    result = runner.invoke(app, ["pretrain", "-c", str(SMOKE), "--store", str(smoke_store),
                                 "--out", str(smoke_detector)])
    assert result.exit_code == 0, result.output
    assert "already finished: nothing trained" in result.output
    sets = [x for o in train_overrides(smoke_store, smoke_detector, finished_run.parents[1])
            for x in ("--set", o)]
    result = runner.invoke(app, ["train", "-c", str(SMOKE), "--method", "multi-frame",
                                 "--out", str(finished_run), *sets])
    assert result.exit_code == 0, result.output
    assert "already finished: nothing trained" in result.output


def test_evaluate_help_names_every_method() -> None:
    from interactron.methods import METHODS, TEST_TIME

    result = runner.invoke(app, ["evaluate", "--help"], env={"COLUMNS": "200"})
    assert result.exit_code == 0
    text = _flat(result.output)
    method = text[text.index("--method "):text.index("--no-adapt")]  # that option's help
    assert [m for m in [*METHODS, *TEST_TIME] if m not in method] == []


def _episode():
    """A frame of three objects: the frozen detector finds 0 and 1, the adapted one finds 1
    and 2 and makes one false detection (a box on no object)."""
    import numpy as np
    import torch

    from interactron.agent import Episode
    from interactron.sim import Observation

    truth = np.array([[4, 4, 20, 20], [30, 4, 50, 24], [10, 40, 30, 60]], np.float32)
    obs = Observation(np.zeros((64, 64, 3), np.uint8), truth, np.array([0, 1, 2]),
                      np.arange(3), np.full(3, 200))

    def det(rows: list[tuple[int, float, list[float]]]) -> dict:
        return {"labels": torch.tensor([r[0] for r in rows]),
                "scores": torch.tensor([r[1] for r in rows]),
                "boxes": torch.tensor([r[2] for r in rows])}

    frozen = det([(0, 0.9, [4, 4, 20, 21]), (1, 0.8, [30, 5, 50, 24]), (2, 0.3, [10, 40, 30, 60])])
    adapted = det([(1, 0.9, [31, 4, 50, 24]), (2, 0.7, [10, 41, 30, 60]),
                   (0, 0.6, [40, 40, 60, 60]), (0, 0.2, [4, 4, 20, 20])])
    return Episode(7, [obs.rgb], [], obs, adapted, frozen)


def test_the_agent_tallies_what_adapting_changed() -> None:
    from types import SimpleNamespace

    from interactron.agent import change, episode_lines, episode_tiles

    ep = _episode()
    c = change(ep, 0.5)
    assert (c.gained, c.lost, c.false_frozen, c.false_adapted) == ([2], [0], 0, 1)
    method = SimpleNamespace(categories=["a", "b", "c"], name="m", does="adapted")
    lines = episode_lines(ep, method, 0.5)
    assert "  m vs frozen: gained c; lost a; false detections 0 -> 1" in lines
    frozen, adapted, truth = episode_tiles(ep, method, 0.5)
    assert adapted.size == frozen.size == truth.size == (128, 128)
    assert change(ep, 0.1).lost == []  # at 0.1 the adapted detector still finds object 0


def test_labels_stay_inside_and_apart_in_a_busy_scene() -> None:
    from interactron.viz import LABEL_H, place_label

    size, taken = (256, 256), [(0.0, 244.0, 120.0, 256.0)]  # a caption at the bottom left
    boxes = [(200.0 + k, 100.0 + 2 * k, 250.0, 140.0) for k in range(8)]  # one on another
    boxes += [(5.0, 240.0, 40.0, 256.0), (-3.0, -5.0, 30.0, 8.0)]  # by the caption, the top
    for box in boxes:
        rect = place_label(box, 80.0, size, taken)
        assert rect[0] >= 0 and rect[2] <= size[0] and rect[1] >= 0 and rect[3] <= size[1]
        assert rect[3] - rect[1] == LABEL_H
        assert all(min(rect[2], t[2]) <= max(rect[0], t[0])
                   or min(rect[3], t[3]) <= max(rect[1], t[1]) for t in taken), (box, rect)
        taken.append(rect)


README = ROOT / "README.md"


def test_the_python_snippet_the_readme_points_to_runs_as_written() -> None:
    import os
    import re
    import subprocess
    import sys

    assert "docs/architecture.md#from-python" in README.read_text()
    page = (ROOT / "docs" / "architecture.md").read_text()
    snippet = re.search(r"```python\n(.*?)```", page[page.index("## From Python"):], re.S)[1]
    env = {**os.environ, "OMP_NUM_THREADS": "1", "PYTHONPATH": str(ROOT / "src")}
    res = subprocess.run([sys.executable, "-c", snippet], cwd=ROOT, capture_output=True,
                         text=True, env=env, timeout=300)
    assert res.returncode == 0, res.stderr
    lines = res.stdout.splitlines()
    assert lines and all(re.fullmatch(r"\w+ 0\.\d\d \[.*\]", ln) for ln in lines), res.stdout


def test_readme_names_every_command_and_the_quick_store() -> None:
    import re

    import typer

    text = " ".join(README.read_text().split())
    listed = re.search(r"lists the commands \(([^)]*)\)", text)[1].split(", ")
    assert sorted(listed) == sorted(typer.main.get_command(app).commands)
    assert "interactron collect --test-only" in text
    assert "--checkpoint checkpoints/cpu/interactron --store data/cpu-test" in text
    assert "interactron report --runs checkpoints/cpu --store data/cpu-test" in text
    assert "torchrun --standalone --nproc_per_node 2 -m interactron train" in text
    assert len(README.read_text().splitlines()) <= 205


def test_evaluate_without_a_store_points_to_test_only(tmp_path: Path,
                                                      monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.chdir(tmp_path)  # a fresh clone: no data/cpu, the shipped config's store
    line = _one_line(runner.invoke(app, ["evaluate", "--checkpoint",
                                         str(ROOT / "checkpoints/cpu/detector")]))
    assert "no store at data/cpu" in line and "--store, e.g. data/cpu-test" in line, line
    assert "collect --test-only" in line
