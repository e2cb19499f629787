"""torchrun training: 2 processes (gloo) end with the weights and trajectory table of 1."""

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest
import torch
from safetensors.torch import load_file

from interactron.distributed import Layout, local_slice

from .conftest import ROOT, SMOKE, smoke_config, train_overrides

# 3 tasks a step over 2 processes: slices of 1 and 2 tasks, so a per-process mean of the
# losses (instead of the batch's share) would give other gradients
SETTINGS = ["train.batch_size=3", "train.epochs=3", "train.eval_every=0",
            "train.average_last=1", "train.explore_per_step=2"]
TOLERANCE = 1e-5


def test_local_slices_partition_the_batch_in_order() -> None:
    for n, world in ((3, 2), (16, 3), (5, 5)):
        parts = [local_slice(list(range(n)), Layout(r, world)) for r in range(world)]
        assert [i for p in parts for i in p] == list(range(n))
        assert max(map(len, parts)) - min(map(len, parts)) <= 1


@pytest.mark.parametrize("method", ["multi-frame", "interactron"])
def test_two_processes_equal_one(method: str, smoke_store: Path, smoke_detector: Path,
                                 tmp_path: Path) -> None:
    from interactron.train import train

    detector = tmp_path / "detector"  # without a feature cache: rank 0 builds it, rank 1 waits
    shutil.copytree(smoke_detector, detector, ignore=shutil.ignore_patterns("features"))
    over = [*train_overrides(smoke_store, detector, tmp_path), *SETTINGS]
    sets = [x for o in over for x in ("--set", o)]
    two = tmp_path / "two"
    cmd = [sys.executable, "-m", "torch.distributed.run", "--standalone", "--nproc_per_node",
           "2", "-m", "interactron", "train", "--method", method, "-c", str(SMOKE), "--out",
           str(two), *sets]
    env = {**os.environ, "OMP_NUM_THREADS": "1", "PYTHONPATH": str(ROOT / "src")}
    res = subprocess.run(cmd, capture_output=True, text=True, env=env, timeout=300)
    assert res.returncode == 0, res.stderr[-3000:]
    one = tmp_path / "one"
    train(smoke_config(*over), method, one, progress=False)
    a, b = load_file(str(two / "model.safetensors")), load_file(str(one / "model.safetensors"))
    assert a.keys() == b.keys()
    pretrained = load_file(str(detector / "model.safetensors"))
    assert any(not torch.equal(a[f"detector.{k}"], v) for k, v in pretrained.items()), \
        "training must have changed θ"
    worst = max((a[k] - b[k]).abs().max().item() for k in a if k != "cost_table")
    assert worst <= TOLERANCE, f"max |2-process - 1-process| = {worst}"
    if method == "interactron":  # IFGA costs are float32 sums of ~100: compared relatively
        table_a, table_b = a["cost_table"], b["cost_table"]
        assert torch.equal(table_a.isnan(), table_b.isnan())
        assert (~table_a.isnan()).sum() == 3 * 3 * 2  # 3 steps x 3 tasks x 2 trajectories
        torch.testing.assert_close(table_a.nan_to_num(), table_b.nan_to_num(), rtol=1e-6,
                                   atol=0)
    log_a, log_b = ([json.loads(x) for x in (d / "log.jsonl").read_text().splitlines()]
                    for d in (two, one))
    assert [e["step"] for e in log_a] == [e["step"] for e in log_b], "rank 0 logs, once"
    for ea, eb in zip(log_a, log_b, strict=True):
        assert ea.get("loss", 0) == pytest.approx(eb.get("loss", 0), rel=1e-5)
