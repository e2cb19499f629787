"""The shipped checkpoints of each preset (checkpoints/cpu, checkpoints/local): they load,
detect, and still match their preset's config (so `interactron reproduce --preset P` starts
from the shipped detector and runs instead of training them)."""

import json
from pathlib import Path

import numpy as np
import pytest
import torch

from interactron.checkpoint import read_checkpoint
from interactron.config import load_config
from interactron.methods import load_method
from interactron.reproduce import PRESETS, SHIPPED, detector_key

from .conftest import SHIPPED_METHODS, SHIPPED_PRESETS

torch.set_num_threads(1)
CPU = SHIPPED / "cpu"


@pytest.mark.parametrize("preset", [*SHIPPED_PRESETS, "mixed"])
def test_the_shipped_detector_is_the_presets_finished_detector(preset: str) -> None:
    cfg = load_config(PRESETS[preset])
    shipped = load_config(SHIPPED / preset / "detector" / "config.yaml")
    assert detector_key(shipped) == detector_key(cfg)
    assert json.loads((SHIPPED / preset / "detector" / "meta.json").read_text())["step"] == \
        cfg.pretrain.iterations


@pytest.mark.parametrize("preset", SHIPPED_PRESETS)
def test_the_shipped_runs_are_the_presets_seed_0(preset: str) -> None:
    """Each shipped method is the run `reproduce --preset P` would train for seed 0 on the
    shipped detector: the same stage key, so the study copies it instead."""
    from interactron.checkpoint import sha256
    from interactron.reproduce import run_key, train_key

    digest = sha256(SHIPPED / preset / "detector" / "model.safetensors")
    cfg = load_config(PRESETS[preset])
    for method in SHIPPED_METHODS[1:]:
        assert run_key(SHIPPED / preset / method, method, finished=False) == \
            train_key(cfg, method, digest), method


@pytest.mark.parametrize("preset", SHIPPED_PRESETS)
@pytest.mark.parametrize("method", SHIPPED_METHODS)
def test_a_shipped_checkpoint_loads_and_detects(preset: str, method: str) -> None:
    model = load_method(SHIPPED / preset / method)
    assert model.name == ("single-frame" if method == "detector" else method)
    size = model.detector.image_size
    frames = np.random.default_rng(0).integers(0, 256, (5, size, size, 3), dtype=np.uint8)
    det = model.detect(list(frames) if model.moves else frames[:1])
    assert det["scores"].numel() > 0 and bool(((det["scores"] >= 0) & (det["scores"] <= 1)).all())
    assert bool((det["boxes"] >= 0).all() and (det["boxes"] <= size).all())


def test_the_mixed_presets_in_domain_control_is_its_seed_0_and_detects_its_categories(
        ) -> None:
    """checkpoints/mixed/in-domain: the control `reproduce --preset mixed --ablations
    in-domain` trains for seed 0 (θ on the random trajectory's frames), on the shipped mixed
    detector, whose 125-class head detects the 25 task categories only."""
    from interactron.ablations.in_domain import IN_DOMAIN
    from interactron.checkpoint import sha256
    from interactron.reproduce import run_key, train_key, variant

    mixed = SHIPPED / "mixed"
    cfg = variant(load_config(PRESETS["mixed"]), seed=0, **IN_DOMAIN["in-domain, trajectory"])
    assert run_key(mixed / "in-domain", "in-domain", finished=False) == train_key(
        cfg, "in-domain", sha256(mixed / "detector" / "model.safetensors"))
    model = load_method(mixed / "in-domain")
    assert model.name == "in-domain" and not model.moves
    assert model.detector.num_classes == 125 > len(model.categories) == 25
    frames = np.random.default_rng(0).integers(0, 256, (1, 128, 128, 3), dtype=np.uint8)
    det = model.detect(frames)
    assert det["labels"].numel() > 0 and int(det["labels"].max()) < len(model.categories)


@pytest.mark.parametrize("preset", SHIPPED_PRESETS)
def test_shipped_files_are_small(preset: str) -> None:
    total = sum(f.stat().st_size for f in Path(SHIPPED / preset).rglob("*") if f.is_file()
                and "features" not in f.parts)
    assert total < 50e6


def test_stage_keys_are_the_shipped_runs_and_move_only_with_what_training_reads() -> None:
    """The key of a stage (the values are this layout's): the shipped run's is the preset's
    (where things go is no part of it), a training knob moves it, a test-time knob does not."""
    from interactron.reproduce import train_key

    shipped = read_checkpoint(CPU / "interactron")[1]
    assert train_key(shipped, "interactron", "digest") == "a382c1cc1478e066"
    assert train_key(load_config(PRESETS["cpu"]), "interactron", "digest") == "a382c1cc1478e066"
    smoke = PRESETS["smoke"]
    key = train_key(load_config(smoke), "multi-frame", "x")
    assert train_key(load_config(smoke, ["adapt.alpha=0.1"]), "multi-frame", "x") == \
        "28ce601358ad902c" != key
    test_only = ["tent.lr=0.5", "pseudo_label.lr=0.5", "view_teacher.lr=0.5",
                 "adapt.at_test=false"]
    assert train_key(load_config(smoke, test_only), "multi-frame", "x") == key


def test_the_inference_speed_benchmark_runs_an_episode_of_the_shipped_interactron() -> None:
    """benchmarks/cpu_time.py's goal 3 (one adaptive episode of the shipped Interactron) runs
    end to end: its policy takes the episode's four actions (its figures are for the report
    only)."""
    import os
    import subprocess
    import sys

    root = Path(__file__).resolve().parents[1]
    res = subprocess.run([sys.executable, str(root / "benchmarks" / "cpu_time.py"), "--goals", "3",
                          "--episodes", "1"], capture_output=True, text=True, timeout=300,
                         env={**os.environ, "OMP_NUM_THREADS": "1"})
    assert res.returncode == 0, res.stderr[-2000:]
    actions = [line for line in res.stdout.splitlines() if "actions: [" in line]
    assert len(actions) == 1 and actions[0].count(",") == 3, res.stdout


def test_the_meta_step_speed_benchmark_runs_both_forms_at_the_cpu_preset() -> None:
    """benchmarks/cpu_time.py's goal-2 worker (random weights, synthetic tasks) runs a timed
    meta-step of each form and prints its figures: the benchmark keeps up with the code."""
    import json
    import os
    import subprocess
    import sys

    root = Path(__file__).resolve().parents[1]
    for what in ("meta", "backward"):
        res = subprocess.run([sys.executable, str(root / "benchmarks" / "cpu_time.py"), "--worker",
                              "2", "fast", "1", "2", "1", what], capture_output=True, text=True,
                             timeout=300, env={**os.environ, "OMP_NUM_THREADS": "1"})
        assert res.returncode == 0, res.stderr[-2000:]
        line = next(x for x in res.stdout.splitlines() if x.startswith("RESULT "))
        assert json.loads(line[len("RESULT "):])["cpu"] > 0
