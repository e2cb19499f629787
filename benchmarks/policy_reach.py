"""Policy reach: how many of the frozen detector's frame-0 misses does a trajectory reach?

    python benchmarks/policy_reach.py [--store data/cpu_val] [--policy RUN ...]

A frame-0 object is *missed* when the frozen detector has no same-class detection with
IoU ≥ 0.5 and score ≥ 0.3 on it. A trajectory *reaches* a missed object when a later frame
of it shows the object at least 1.5× larger (visible pixels) than frame 0 does, or the
frozen detector detects it there (same rule). Printed per policy: the fraction of missed
objects reached, and of all frame-0 objects seen 1.5× larger. Policies: uniform random (the
exact mean over all 4ⁿ trajectories of each task), the best trajectory of each task (the
ceiling), fixed action sequences, trained runs (``--policy``: their own rollouts) and, with
``--ifga RUN``, each task's lowest-IFGA trajectory under RUN's learned loss (what P_exp would
clone: chosen with frame 0's labels).
"""

from __future__ import annotations

import argparse
import itertools
import json
from pathlib import Path

import numpy as np
import torch
from tqdm import tqdm

from interactron.data.features import build_cache
from interactron.data.store import Store
from interactron.data.tree import follow
from interactron.methods import load_method
from interactron.metrics import trajectory_rng
from interactron.sim.base import ACTION_NAMES, Action

ROOT = Path(__file__).parents[1]
SCORE, IOU, LARGER = 0.3, 0.5, 1.5


def iou_matrix(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """IoU of xyxy boxes (N, 4) × (M, 4)."""
    lt = np.maximum(a[:, None, :2], b[None, :, :2])
    rb = np.minimum(a[:, None, 2:], b[None, :, 2:])
    inter = np.clip(rb - lt, 0, None).prod(-1)
    area = lambda x: (x[:, 2] - x[:, 0]) * (x[:, 3] - x[:, 1])  # noqa: E731
    return inter / np.maximum(area(a)[:, None] + area(b)[None] - inter, 1e-9)


def detected(det: dict, boxes: np.ndarray, cats: np.ndarray) -> np.ndarray:
    """Whether each truth box has a same-class detection (IoU ≥ 0.5, score ≥ 0.3)."""
    keep = det["scores"] >= SCORE
    dboxes, dlabels = det["boxes"][keep], det["labels"][keep]
    if not len(boxes) or not len(dboxes):
        return np.zeros(len(boxes), dtype=bool)
    ok = (iou_matrix(boxes, dboxes) >= IOU) & (cats[:, None] == dlabels[None])
    return ok.any(1)


def task_table(store: Store, cache, detector, task: int) -> dict:
    """For one task: the frame-0 objects, which are missed, and per state whether each is
    seen 1.5× larger or detected."""
    rec = store.task("test", task)
    n = rec.num_states
    frames = cache.gather([task], [list(range(n))])
    with torch.no_grad():
        out = detector.head({"memory": frames.memory[0], "ref": frames.ref[0],
                             "pos": detector.pos.expand(n, -1, -1)})
        dets = [{k: v.numpy() for k, v in d.items()} for d in detector.detections(out)]
    boxes0, cats0, ids0, areas0 = (np.asarray(x) for x in rec.file.truth(0))
    missed = ~detected(dets[0], boxes0.astype(float), cats0)
    larger = np.zeros((n, len(ids0)), dtype=bool)
    found = np.zeros((n, len(ids0)), dtype=bool)
    for s in range(n):
        b, c, ids, areas = (np.asarray(x) for x in rec.file.truth(s))
        pos = {int(i): k for k, i in enumerate(ids)}
        hit = detected(dets[s], b.astype(float), c)
        for j, i in enumerate(ids0):
            k = pos.get(int(i))
            if k is not None:
                larger[s, j] = areas[k] >= LARGER * max(float(areas0[j]), 1.0)
                found[s, j] = hit[k]
    return {"missed": missed, "larger": larger, "reached": larger | found,
            "transitions": rec.transitions}


def reach(table: dict, states: list[int]) -> tuple[np.ndarray, np.ndarray]:
    """(missed objects reached, objects seen larger) along ``states`` (frame 0 excluded)."""
    later = states[1:]
    return table["reached"][later].any(0), table["larger"][later].any(0)


def lowest_ifga(run: str, cache, every: list[tuple[int, ...]], chunk: int = 64) -> list[int]:
    """Each task's index (into ``every``, base-A order) of the trajectory of lowest IFGA under
    ``run``'s learned loss."""
    model = load_method(run)
    assert len(every) == model.n_actions ** cache.depth
    return [int(torch.cat([c for *_, c in model.every_trajectory(cache, task, chunk)]).argmin())
            for task in tqdm(range(cache.num_tasks), desc=f"IFGA of {Path(run).name}")]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--store", default="data/cpu_val")
    ap.add_argument("--detector", default=str(ROOT / "checkpoints" / "cpu" / "detector"))
    ap.add_argument("--policy", nargs="*", default=[], help="trained runs to roll out")
    ap.add_argument("--ifga", nargs="*", default=[],
                    help="Interactron runs: also the reach of each task's lowest-IFGA trajectory")
    ap.add_argument("--out", default=None)
    args = ap.parse_args()
    torch.set_num_threads(1)
    store = Store(args.store)
    model = load_method(args.detector)
    detector = model.detector.eval()
    cache = build_cache(detector, args.detector, store, "test", progress=True)
    depth = cache.depth
    tables = [task_table(store, cache, detector, t) for t in range(cache.num_tasks)]
    n_missed = sum(int(t["missed"].sum()) for t in tables)
    n_objects = sum(len(t["missed"]) for t in tables)
    print(f"{store.root}: {cache.num_tasks} tasks, {n_objects} frame-0 objects, "
          f"{n_missed} missed by the frozen detector ({100 * n_missed / n_objects:.0f} %)")
    every = list(itertools.product(range(4), repeat=depth))
    per_traj = []  # (tasks, 4^n) missed reached, larger seen
    for t in tables:
        rows = [reach(t, follow(t["transitions"], a)) for a in every]
        per_traj.append((np.array([r[0][t["missed"]].sum() for r in rows]),
                         np.array([r[1].sum() for r in rows])))
    rows = []

    def line(name: str, missed_reached: float, seen_larger: float) -> None:
        rows.append({"policy": name, "missed_reached": missed_reached,
                     "seen_larger": seen_larger})
        print(f"  {name:34s} misses reached {100 * missed_reached:5.1f} %   objects seen "
              f"1.5x larger {100 * seen_larger:5.1f} %", flush=True)

    line("uniform random (exact mean)", sum(p[0].mean() for p in per_traj) / n_missed,
         sum(p[1].mean() for p in per_traj) / n_objects)
    line("best trajectory of each task", sum(p[0].max() for p in per_traj) / n_missed,
         sum(p[1].max() for p in per_traj) / n_objects)
    for a in range(4):
        k = every.index((a,) * depth)
        line(f"always {ACTION_NAMES[Action(a)]}", sum(p[0][k] for p in per_traj) / n_missed,
             sum(p[1][k] for p in per_traj) / n_objects)
    for run in args.policy:
        m = load_method(run)
        got_m, got_l = 0, 0
        for task, t in enumerate(tables):
            with torch.no_grad():
                states = m.rollout(cache, task, trajectory_rng(m.cfg.seed, task))
            r_m, r_l = reach(t, states)
            got_m += int(r_m[t["missed"]].sum())
            got_l += int(r_l.sum())
        line(f"{run}", got_m / n_missed, got_l / n_objects)
    for run in args.ifga:
        ks = lowest_ifga(run, cache, every)
        line(f"lowest IFGA, {run}", sum(p[0][k] for p, k in zip(per_traj, ks, strict=True))
             / n_missed, sum(p[1][k] for p, k in zip(per_traj, ks, strict=True)) / n_objects)
    if args.out:
        Path(args.out).write_text(json.dumps(rows, indent=1))


if __name__ == "__main__":
    main()
