"""Compare the two trajectory costs a policy can imitate: IFGA (paper) and the post-adaptation
frame-0 loss (the authors' code), in hindsight on the test tasks.

    python benchmarks/trajectory_costs.py --checkpoint runs/cpu/interactron/seed0 [--tasks 100]

For every test task, every one of the 4ⁿ trajectories is scored with both costs using frame 0's
labels (an oracle: this is an analysis, not a method). Printed: the rank correlation of the two
costs, how often their best trajectories agree, and the COCO metrics of adapting along the
trajectory each cost picks, next to a random trajectory and the model's own policy.
"""

from __future__ import annotations

import argparse
import itertools

import numpy as np
import torch
from scipy.stats import spearmanr
from tqdm import tqdm

from interactron.checkpoint import detector_of
from interactron.coco import coco_metrics, to_coco_results
from interactron.data.features import TaskFrames, build_cache
from interactron.data.store import Store
from interactron.evaluation import trajectory_rng
from interactron.methods import load_method
from interactron.methods.base import first_frame, frame, task_slice


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--checkpoint", required=True)
    ap.add_argument("--tasks", type=int, default=100)
    ap.add_argument("--chunk", type=int, default=64)
    args = ap.parse_args()
    torch.set_num_threads(1)
    model = load_method(args.checkpoint)
    cfg = model.cfg
    store = Store(cfg.store)
    cache = build_cache(model.detector, detector_of(args.checkpoint), store, "test",
                        cfg.train.feature_dtype)
    depth = cache.depth
    every = [list(a) for a in itertools.product(range(model.n_actions), repeat=depth)]
    theta = {k: v.detach() for k, v in model.theta().items()}
    picks: dict[str, list] = {"random trajectory": [], "lowest IFGA": [],
                              "lowest adapted loss": [], "the model's policy": []}
    rhos, same = [], 0
    n = min(args.tasks, cache.num_tasks)
    for t in tqdm(range(n), desc="test tasks"):
        ifga, loss, dets = [], [], []
        for acts, frames, g_ada, cost in model.every_trajectory(cache, t, args.chunk):
            ifga.append(cost)
            with torch.no_grad():
                adapted = model.inner_step(theta, g_ada)
                out = frame(model.decode(adapted, first_frame(frames), per_task=True), 0)
                loss += [model.detection_loss(task_slice(out, i), [frames.targets[i][0]]).item()
                         for i in range(len(acts))]
                dets += model.detector.detections(out)
        ifga_all = torch.cat(ifga).numpy()
        loss_all = np.array(loss)
        rhos.append(spearmanr(ifga_all, loss_all).statistic)
        same += int(ifga_all.argmin() == loss_all.argmin())
        rng = trajectory_rng(cfg.seed, t)
        picks["random trajectory"].append(dets[int(rng.integers(len(every)))])
        picks["lowest IFGA"].append(dets[int(ifga_all.argmin())])
        picks["lowest adapted loss"].append(dets[int(loss_all.argmin())])
        with torch.no_grad():
            states = model.rollout(cache, t, trajectory_rng(cfg.seed, t))
            own = cache.gather([t], [states])
            picks["the model's policy"].append(model.detector.detections(model.predict(
                TaskFrames(own.memory, own.ref, own.targets, moves=own.moves)))[0])
    print(f"{args.checkpoint}: {n} test tasks x {len(every)} trajectories")
    print(f"  Spearman rank correlation of IFGA and adapted loss: mean {np.mean(rhos):.3f}, "
          f"median {np.median(rhos):.3f}; same best trajectory in {same}/{n} tasks")
    gt = store.coco_path("test_frame0")
    print("  frame-0 metrics after adapting along the trajectory picked by:")
    for name, dets in picks.items():
        m = coco_metrics(gt, to_coco_results(dets, [t + 1 for t in range(n)]), store.image_size)
        print(f"    {name:22s} AP {m['AP']:.3f}  AP50 {m['AP50']:.3f}  AP75 {m['AP75']:.3f}")


if __name__ == "__main__":
    main()
