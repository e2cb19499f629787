"""Shared fixtures: one thread per process, a private asset cache, a tiny collected store."""

from __future__ import annotations

import os

os.environ.setdefault("OMP_NUM_THREADS", "1")

from pathlib import Path

import pytest

from interactron.config import Config, load_config

ROOT = Path(__file__).resolve().parents[1]
SMOKE = ROOT / "configs" / "smoke.yaml"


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
