import json
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from interactron.data.collect import collect, plan_units
from interactron.data.store import (
    FORMAT_VERSION,
    FramesFile,
    Store,
    StoreError,
    unit_path,
    write_frames_file,
)
from interactron.data.tree import build_tree
from interactron.integrity import sealed_json
from interactron.sim.base import Observation, Pose, apply_action

from .conftest import ROOT, SMOKE, smoke_config


def _obs(rng: np.random.Generator, n: int) -> Observation:
    boxes = np.sort(rng.uniform(0, 32, (n, 4)).astype(np.float32).reshape(n, 2, 2), 1)
    return Observation(rng.integers(0, 255, (32, 32, 3), dtype=np.uint8),
                       boxes.transpose(0, 2, 1).reshape(n, 4), rng.integers(0, 20, n),
                       rng.integers(0, 99, n), rng.integers(1, 500, n))


def test_frames_file_round_trip(tmp_path: Path) -> None:
    rng = np.random.default_rng(0)
    obs = [_obs(rng, n) for n in (3, 0, 5)]
    path = tmp_path / "t.h5"
    write_frames_file(path, obs, {"scene": 4}, {"poses": np.ones((3, 3))}, "png", 100)
    f = FramesFile(path)
    assert len(f) == 3 and f.attrs["scene"] == 4 and f.array("poses").shape == (3, 3)
    for i, o in enumerate(obs):
        fr = f.frame(i)
        assert np.array_equal(fr.rgb, o.rgb)  # png is lossless
        for name in ("boxes", "categories", "instance_ids", "areas"):
            assert np.array_equal(getattr(fr, name), getattr(o, name))
    assert not list(tmp_path.glob(".*.tmp"))


def test_smoke_store_contents(smoke_store: Path) -> None:
    st = Store(smoke_store, expect=smoke_config().to_dict())
    cfg = smoke_config()
    assert st.counts["pretrain_frames"] == cfg.collect.n_pretrain_frames
    assert st.num_tasks("train") == 3 and st.num_tasks("test") == 2
    free = build_tree(Pose(0, 0, 0), cfg.collect.depth, lambda p, a: apply_action(p, a, 0.25, 30))
    for split in ("train", "test"):
        for i in range(st.num_tasks(split)):
            task = st.task(split, i)
            assert 1 < task.num_states <= free.num_states
            assert task.depth.max() <= cfg.collect.depth
            fr = task.frame(0)
            assert fr.rgb.shape == (64, 64, 3)
            assert len(fr.boxes) >= cfg.collect.min_objects
            # Stored transitions reproduce stored poses: turning changes only the heading.
            s = task.transitions[0, 2]
            assert task.poses[s][2] == pytest.approx((task.poses[0][2] + 30) % 360)
    # Frame-0 annotations load as COCO ground truth.
    from faster_coco_eval import COCO

    gt = COCO(str(st.coco_path("test_frame0")))
    assert len(gt.getImgIds()) == 2
    n0 = sum(len(st.task("test", i).frame(0).boxes) for i in range(2))
    assert len(gt.getAnnIds()) == n0 == st.counts["test_frame0_objects"]
    ann = gt.loadAnns(gt.getAnnIds())[0]
    assert ann["category_id"] >= 1 and len(ann["bbox"]) == 4


def test_collection_is_identical_across_worker_counts(smoke_store: Path, tmp_path: Path) -> None:
    manifest = collect(smoke_config(), tmp_path / "par", workers=2, progress=False)
    serial = json.loads((smoke_store / "manifest.json").read_text())
    assert manifest["checksums"] == serial["checksums"]


def test_resume_after_kill_minus_9(smoke_store: Path, tmp_path: Path) -> None:
    root = tmp_path / "killed"
    cfg = smoke_config("collect.n_train_tasks=6")
    n_units = len(plan_units(cfg))
    cmd = [sys.executable, "-m", "interactron", "collect", "--config", str(SMOKE),
           "--set", "collect.n_train_tasks=6", "--out", str(root), "--workers", "0"]
    proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
                            cwd=ROOT, env={**os.environ, "PYTHONUNBUFFERED": "1"})
    deadline = time.time() + 120
    while time.time() < deadline and len(list(root.glob("*/*.h5"))) < 2:
        time.sleep(0.05)
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    done = len(list(root.glob("*/*.h5")))
    assert 2 <= done < n_units, "the kill should land mid-collection"
    assert not (root / "manifest.json").exists()
    with pytest.raises(StoreError, match="incomplete"):
        Store(root)
    manifest = collect(cfg, root, workers=0, progress=False)
    fresh = collect(cfg, tmp_path / "fresh", workers=0, progress=False)
    assert manifest["checksums"] == fresh["checksums"]
    assert Store(root).num_tasks("train") == 6


def test_store_errors_name_the_fix(smoke_store: Path, tmp_path: Path) -> None:
    with pytest.raises(StoreError, match=r"no store at .*interactron collect"):
        Store(tmp_path / "missing")
    with pytest.raises(StoreError, match=r"sim.image_size is 64 in the store but 96"):
        Store(smoke_store, expect=smoke_config("sim.image_size=96").to_dict())
    bad = tmp_path / "old"
    bad.mkdir()
    manifest = json.loads((smoke_store / "manifest.json").read_text())
    (bad / "manifest.json").write_bytes(sealed_json({**manifest, "format_version": 0}))
    with pytest.raises(StoreError, match=f"format version 0, this interactron reads "
                                         f"{FORMAT_VERSION}"):
        Store(bad)
    (bad / "manifest.json").write_text("{not json")
    with pytest.raises(StoreError, match=r"manifest.json is damaged \(not JSON"):
        Store(bad)
    # Collecting another config into an existing store is refused and changes nothing.
    before = sorted(p.name for p in smoke_store.rglob("*"))
    with pytest.raises(StoreError, match=r"another config .*collect.depth is 2"):
        collect(smoke_config("collect.depth=3"), smoke_store, workers=0, progress=False)
    assert sorted(p.name for p in smoke_store.rglob("*")) == before
    # A damaged store (a unit file gone) says so when read.
    damaged = tmp_path / "damaged"
    collect(smoke_config(), damaged, workers=0, progress=False)
    unit_path(damaged, "test", 1).unlink()
    with pytest.raises(StoreError, match=r"lacks test/task_00001.h5; it is damaged: rerun"):
        Store(damaged).task("test", 1)


def test_dataloader_workers_read_states_at_random(smoke_store: Path) -> None:
    import torch
    from torch.utils.data import DataLoader, Dataset

    st = Store(smoke_store)
    index = [(i, s) for i in range(st.num_tasks("train"))
             for s in range(st.task("train", i).num_states)]

    class States(Dataset):
        def __len__(self) -> int:
            return len(index)

        def __getitem__(self, k: int) -> torch.Tensor:
            task, state = index[k]
            return torch.from_numpy(st.task("train", task).frame(state).rgb.copy())

    st.task("train", 0).frame(0)  # files opened in the parent must be reopened by workers
    order = torch.randperm(len(index), generator=torch.Generator().manual_seed(0)).tolist()
    loader = DataLoader(States(), batch_size=4, sampler=order, num_workers=2)
    got = torch.cat(list(loader))
    want = torch.stack([States()[k] for k in order])
    assert torch.equal(got, want)


def test_two_shards_merge_into_the_direct_collection(smoke_store: Path, tmp_path: Path) -> None:
    from typer.testing import CliRunner

    from interactron.cli import app

    runner = CliRunner()
    shards = [tmp_path / f"shard{i}" for i in range(2)]
    for i, d in enumerate(shards):
        res = runner.invoke(app, ["collect", "-c", str(SMOKE), "--shard", f"{i}/2", "--out",
                                  str(d), "--workers", "0"])
        assert res.exit_code == 0, res.output
    own = [{str(p.relative_to(d)) for p in d.glob("*/*.h5")} for d in shards]
    every = {str(p.relative_to(smoke_store)) for p in smoke_store.glob("*/*.h5")}
    assert own[0] and own[1] and not own[0] & own[1] and own[0] | own[1] == every
    with pytest.raises(StoreError, match="one shard of a collection; merge"):
        Store(shards[0])
    merged = tmp_path / "merged"
    res = runner.invoke(app, ["merge-stores", str(merged), *map(str, shards)])
    assert res.exit_code == 0, res.output
    a = json.loads((merged / "manifest.json").read_text())
    b = json.loads((smoke_store / "manifest.json").read_text())
    for key in ("identity", "counts", "pretrain_shards", "checksums", "categories", "bytes"):
        assert a[key] == b[key], key
    for name in ("pretrain", "train_frame0", "test_frame0"):
        assert (merged / "coco" / f"{name}.json").read_bytes() == \
            (smoke_store / "coco" / f"{name}.json").read_bytes()
    for rel in every:
        x, y = FramesFile(merged / rel), FramesFile(smoke_store / rel)
        assert len(x) == len(y) > 0
        for i in range(len(x)):
            fx, fy = x.frame(i), y.frame(i)
            assert np.array_equal(fx.rgb, fy.rgb) and np.array_equal(fx.boxes, fy.boxes)
    # a shard of another config (another seed) is refused in one line, and so is a gap
    other = tmp_path / "other"
    res = runner.invoke(app, ["collect", "-c", str(SMOKE), "--set", "seed=1", "--shard", "1/2",
                              "--out", str(other), "--workers", "0"])
    assert res.exit_code == 0, res.output
    for args, message in (([shards[0], other], "another config than"),
                          ([shards[0]], "shards 1/2 are missing"),
                          ([shards[0], tmp_path / "none"], "not a collection shard")):
        res = runner.invoke(app, ["merge-stores", str(tmp_path / "refused"), *map(str, args)])
        lines = [ln for ln in res.output.splitlines() if ln.strip()]
        assert res.exit_code == 2 and len(lines) == 1 and message in lines[0], res.output
    assert not (tmp_path / "refused").exists()


def test_simulator_crashes_are_retried_then_reported(smoke_store: Path, tmp_path: Path,
                                                     monkeypatch: pytest.MonkeyPatch) -> None:
    from typer.testing import CliRunner

    from interactron.cli import app
    from interactron.data.collect import FAULT_ENV

    runner = CliRunner()
    root = tmp_path / "crashy"
    args = ["collect", "-c", str(SMOKE), "--out", str(root), "--workers", "0", "--set",
            "collect.max_retries=2"]
    monkeypatch.setenv(FAULT_ENV, "train:1:3")  # one crash more than the retries allow
    res = runner.invoke(app, args)
    errors = [ln for ln in res.output.splitlines() if ln.startswith("error:")]  # after the bar
    assert res.exit_code == 2 and len(errors) == 1 and "Traceback" not in res.output
    assert "train unit 1 " in errors[0] and "failed 3 times" in errors[0], errors[0]
    assert not unit_path(root, "train", 1).exists() and not (root / "manifest.json").exists()
    monkeypatch.setenv(FAULT_ENV, "train:1:2")  # the rerun resumes; two crashes are retried
    res = runner.invoke(app, args)
    assert res.exit_code == 0, res.output
    retried = json.loads((root / "manifest.json").read_text())
    assert retried["checksums"] == json.loads((smoke_store / "manifest.json").read_text())[
        "checksums"]


def test_a_manifest_of_an_older_layout_is_refused_then_migrated_keeping_its_keys(
        smoke_store: Path, tmp_path: Path) -> None:
    """A manifest written before the added settings (sim.world, collect.start_offset, ...)
    existed, as every store collected then: refused with the command; `migrate` writes them at
    their added_at values, and the keyed identity, the digest and the feature-cache folder of
    the store stay those its old manifest had."""
    from interactron.data.features import cache_dir
    from interactron.data.store import keyed_identity
    from interactron.integrity import read_json, sha256
    from interactron.migrate import migrate

    old = tmp_path / "old"
    shutil.copytree(smoke_store, old, ignore=shutil.ignore_patterns(".lock"))
    manifest = read_json(old / "manifest.json", "")
    manifest["identity"] = keyed_identity(manifest["identity"])  # the old form
    assert "world" not in manifest["identity"]["sim"]
    assert "start_offset" not in manifest["identity"]["collect"]
    (old / "manifest.json").write_bytes(sealed_json(manifest))
    digest = sha256(old / "manifest.json")  # what keyed the old store's caches
    with pytest.raises(StoreError, match=f"lacks sim.world.*`interactron migrate {old}`"):
        Store(old)
    assert migrate(tmp_path) == [old / "manifest.json"] and migrate(tmp_path) == []
    store = Store(old, expect=smoke_config().to_dict())
    assert store.manifest["identity"]["collect"]["start_offset"] == []
    assert keyed_identity(store.manifest["identity"]) == manifest["identity"]
    assert store.digest == digest != sha256(old / "manifest.json")
    assert cache_dir(tmp_path, store, "test") == tmp_path / f"old-{digest[:12]}" / "test"
