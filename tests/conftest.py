"""Shared fixtures: one thread per process, a private asset cache, a tiny collected store."""

from __future__ import annotations

import os

os.environ.setdefault("OMP_NUM_THREADS", "1")

import re
from pathlib import Path

import pytest

from interactron.config import Config, load_config

ROOT = Path(__file__).resolve().parents[1]
SMOKE = ROOT / "configs" / "smoke.yaml"
SHIPPED_PRESETS = ("cpu", "local")  # the presets whose runs checkpoints/ holds
SHIPPED_METHODS = ("detector", "multi-frame", "interactron-rand", "interactron")  # each one's


@pytest.fixture(scope="session", autouse=True)
def _asset_cache(tmp_path_factory: pytest.TempPathFactory) -> None:
    """Generate textures and room meshes into a fresh cache, as on a new machine."""
    os.environ["INTERACTRON_CACHE"] = str(tmp_path_factory.mktemp("cache"))


def smoke_config(*overrides: str) -> Config:
    return load_config(SMOKE, list(overrides))


@pytest.fixture(scope="session")
def smoke_store(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The smoke preset collected once, in this process."""
    from interactron.data.collect import collect

    root = tmp_path_factory.mktemp("store") / "smoke"
    collect(smoke_config(), root, workers=0, progress=False)
    return root


@pytest.fixture(scope="session")
def smoke_detector(smoke_store: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A detector pretrained for a few steps on the smoke store (good for mechanics only)."""
    from interactron.pretrain import pretrain

    out = tmp_path_factory.mktemp("detector") / "detector"
    pretrain(smoke_config(), smoke_store, out, progress=False)
    return out


def train_overrides(store: Path, detector: Path, out: Path) -> list[str]:
    """--set lines pointing a smoke training run at fixture paths."""
    return [f"store={store}", f"train.detector={detector}", f"train.out={out}"]


@pytest.fixture(scope="session")
def finished_run(smoke_store: Path, smoke_detector: Path,
                 tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A finished multi-frame smoke run (through the Python API)."""
    from interactron.train import train

    out = tmp_path_factory.mktemp("runs")
    run = out / "multi-frame" / "seed0"
    train(smoke_config(*train_overrides(smoke_store, smoke_detector, out)), "multi-frame", run,
          progress=False)
    return run


def stopped_run(store: Path, detector: Path, out: Path) -> Path:
    """A multi-frame run stopped after 2 of its steps, as a kill leaves it."""
    from interactron.train import train

    train(smoke_config(*train_overrides(store, detector, out)), "multi-frame", out / "run",
          max_steps=2, progress=False)
    return out / "run"


BAR = re.compile(r"\d+%\|")  # a tqdm progress line


def error_line(code: int, stderr: str, output: str = "") -> str:
    """The one line of a command that must fail: exit 2, one 'error:' line on stderr besides
    progress bars, no traceback anywhere."""
    lines = [ln for ln in stderr.replace("\r", "\n").splitlines()
             if ln.strip() and not BAR.search(ln)]
    assert code == 2 and len(lines) == 1 and lines[0].startswith("error: "), (code, stderr)
    assert "Traceback" not in stderr + output, stderr + output
    return lines[0]


def files_of(root: Path) -> dict[str, bytes]:
    """Every file under ``root`` and its bytes, but the lock file (a writer's pid)."""
    return {str(p.relative_to(root)): p.read_bytes() for p in sorted(root.rglob("*"))
            if p.is_file() and p.name != ".lock"}
