"""The mixed pretraining (configs/mixed.yaml): worlds with categories beyond the tasks', and
one vocabulary over their stores in which the task store's categories keep their ids."""

from pathlib import Path

import pytest
import torch

from interactron.config import ConfigError, load_config
from interactron.data.datasets import PretrainFrames, vocabulary
from interactron.data.store import Store
from interactron.sim.bullet.assets import category_names, extra_categories, twin_categories

from .conftest import ROOT, SMOKE, smoke_config

torch.set_num_threads(1)
EXTRA = 4


def test_extra_categories_follow_the_task_vocabulary_and_are_never_a_twins_mesh() -> None:
    base, wide = category_names(0), category_names(0, EXTRA)
    assert wide[:len(base)] == base and len(wide) == len(base) + EXTRA
    assert [c.name for c in extra_categories(EXTRA)] == wide[len(base):]
    assert extra_categories(EXTRA) == extra_categories(2 * EXTRA)[:EXTRA]  # a fixed draw
    twins = {c.file for c in twin_categories(500)}
    assert not twins & {c.file for c in extra_categories(500)}


def test_the_vocabulary_keeps_the_evaluated_ids_and_holds_more() -> None:
    names, ids = vocabulary(["a", "b", "c"], [["b", "x", "a"], ["y", "x"]])
    assert names == ["a", "b", "c", "x", "y"]
    assert ids[0].tolist() == [1, 3, 0] and ids[1].tolist() == [4, 3]


@pytest.fixture(scope="module")
def mixture_world(smoke_store: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A smoke-sized world of the mixture: other scenes, the alt domain, EXTRA categories
    more, pretraining frames only; its config file, and its store collected beside the smoke
    store (where a mixture's stores lie)."""
    from interactron.data.collect import collect

    root = tmp_path_factory.mktemp("mixture")
    path, store = root / "world.yaml", smoke_store.parent / "smoke_mixture"
    path.write_text(f"extends: {SMOKE}\nstore: data/smoke_mixture\n"
                    f"sim:\n  domain: alt\n  world_seed: 1\n  extra_categories: {EXTRA}\n"
                    "  clutter: 3.0\n"
                    "collect:\n  n_pretrain_frames: 24\n  n_train_tasks: 0\n  n_test_tasks: 0\n")
    collect(load_config(path), store, workers=0, progress=False)
    return path


def test_mixed_pretraining_reads_every_world_in_one_vocabulary(
        smoke_store: Path, mixture_world: Path, tmp_path: Path) -> None:
    """The mixture's frames carry labels of the wider vocabulary, the task store's frames
    their own ids; the detector's head holds the vocabulary and its meta records it, while
    its categories stay the task store's (what evaluation scores)."""
    from interactron.checkpoint import read_checkpoint
    from interactron.pretrain import mixed, pretrain

    store = Store(smoke_store)
    n_eval = len(store.categories)
    cfg = smoke_config(f"store={smoke_store}", f"pretrain.mixture=[{mixture_world}]",
                       f"detector.num_classes={n_eval + EXTRA}", "pretrain.iterations=2")
    data, names = mixed(cfg, store, PretrainFrames(store))
    assert names[:n_eval] == store.categories and len(names) == n_eval + EXTRA
    own = [data[k][1]["labels"] for k in range(len(PretrainFrames(store)))]
    other = [data[k][1]["labels"] for k in range(len(PretrainFrames(store)), len(data))]
    assert torch.equal(torch.cat(own), torch.cat([PretrainFrames(store)[k][1]["labels"]
                                                  for k in range(len(own))]))
    assert (torch.cat(other) >= n_eval).any(), "the mixture must show categories beyond the tasks'"
    out = tmp_path / "detector"
    pretrain(cfg, smoke_store, out, progress=False)
    weights, _, meta = read_checkpoint(out)
    assert meta["categories"] == store.categories and meta["vocabulary"] == names
    assert weights["head.class_embed.weight"].shape[0] == n_eval + EXTRA


def test_a_mixture_wider_than_the_head_is_refused_in_one_line(
        smoke_store: Path, mixture_world: Path) -> None:
    from interactron.pretrain import mixed

    store = Store(smoke_store)
    cfg = smoke_config(f"store={smoke_store}", f"pretrain.mixture=[{mixture_world}]")
    want = len(store.categories) + EXTRA
    with pytest.raises(ConfigError, match=rf"set detector.num_classes: {want}"):
        mixed(cfg, store, PretrainFrames(store))


def test_the_mixed_preset_evaluates_the_cpu_presets_categories_with_a_wider_head() -> None:
    mixed_cfg = load_config(ROOT / "configs" / "mixed.yaml")
    cpu = load_config(ROOT / "configs" / "cpu.yaml")
    assert mixed_cfg.store == cpu.store and mixed_cfg.sim == cpu.sim  # the same task world
    worlds = [load_config(ROOT / p) for p in mixed_cfg.pretrain.mixture]
    names, _ = vocabulary(category_names(0), [category_names(w.sim.twin_pairs,
                                                             w.sim.extra_categories)
                                              for w in worlds])
    assert mixed_cfg.detector.num_classes == len(names) > len(category_names(0))
    frames = sum(w.collect.n_pretrain_frames for w in worlds)
    assert frames >= 3 * cpu.collect.n_pretrain_frames, "the task domain is a minority"


def test_a_wider_head_detects_the_data_categories_only() -> None:
    """Detections never carry an id beyond the data's categories, even where those classes
    score highest (the softmax form keeps its no-object column out of it too)."""
    from interactron.models.detr.detector import Detector

    for focal in ("true", "false"):
        cfg = smoke_config("detector.num_classes=9", f"detector.focal={focal}").detector
        det = Detector(cfg, 5, 64)
        width = 9 if focal == "true" else 10
        logits = torch.full((1, cfg.num_queries, width), -5.0)
        logits[..., 5:9] = 5.0  # the vocabulary's other classes win everywhere
        boxes = torch.full((1, cfg.num_queries, 4), 0.5)
        found = det.detections({"logits": logits, "boxes": boxes})[0]
        assert len(found["labels"]) > 0 and int(found["labels"].max()) < 5


def test_the_in_domain_control_learns_theta_from_the_training_tasks_only(
        smoke_store: Path, smoke_detector: Path, tmp_path: Path, monkeypatch) -> None:
    """The in-domain control trains θ alone (no supervisor) with the detection loss: its
    loss falls, its checkpoint loads and detects on frame 0 unadapted, and every batch it
    trained on came from the training split's cache (no test or validation task)."""
    import json

    from interactron import train as training
    from interactron.methods import load_method

    from .conftest import train_overrides

    read, batch_frames = [], training.batch_frames
    monkeypatch.setattr(training, "batch_frames", lambda method, cache, tasks, *rest: (
        read.append((cache.dir.name, list(tasks), method.moves))
        or batch_frames(method, cache, tasks, *rest)))
    logs = {}
    for frames in ("first", "trajectory"):
        out = tmp_path / frames
        cfg = smoke_config(*train_overrides(smoke_store, smoke_detector, tmp_path),
                           f"train.in_domain_frames={frames}", "train.epochs=6",
                           "train.lr_detector=0.003")
        training.train(cfg, "in-domain", out, progress=False)
        method = load_method(out)
        assert not hasattr(method, "supervisor") and not method.moves
        log = [json.loads(line) for line in (out / "log.jsonl").read_text().splitlines()]
        logs[frames] = [r["loss"] for r in log if "loss" in r]
    assert logs["first"][-1] < logs["first"][0]
    assert logs["trajectory"][-1] < logs["trajectory"][0]
    n_train = Store(smoke_store).num_tasks("train")
    assert read and {split for split, _, _ in read} == {"train"}
    assert all(0 <= k < n_train for _, tasks, _ in read for k in tasks)
    assert {moves for *_, moves in read} == {False, True}  # frame 0 alone, then trajectories
