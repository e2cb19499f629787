"""Compare the two trajectory costs a policy can imitate: IFGA (paper) and the post-adaptation
frame-0 loss (the authors' code), in hindsight on the test tasks.

    python -m interactron.experiments trajectory_costs --run runs/cpu/interactron/seed0
        [--tasks 100]

For every test task, every one of the 4ⁿ trajectories is scored with both costs using frame 0's
labels (an oracle: this is an analysis, not a method). Printed: the rank correlation of the two
costs, how often their best trajectories agree, and the COCO metrics of adapting along the
trajectory each cost picks, next to a random trajectory and the model's own policy.
"""

from __future__ import annotations

import itertools

import numpy as np
import torch
from scipy.stats import spearmanr
from tqdm import tqdm

from interactron.checkpoint import detector_of
from interactron.coco import to_coco_results
from interactron.data.features import build_cache
from interactron.data.store import Store
from interactron.evaluation import trajectory_rng
from interactron.experiments.flags import out_path, parser, setup
from interactron.experiments.gradients import every_trajectory
from interactron.experiments.results import Result, new_result, row, write_result
from interactron.experiments.scoring import Scorer
from interactron.frames import TaskFrames
from interactron.methods import load_method
from interactron.methods.base import first_frame, frame, task_slice


def costs(run: str, tasks: int, chunk: int, result: Result) -> None:
    """Both costs of every trajectory of ``run``'s first ``tasks`` test tasks, into
    ``result``'s rows (and printed)."""
    model = load_method(run)
    cfg = model.cfg
    store = Store(cfg.store)
    cache = build_cache(model.detector, detector_of(run), store, "test",
                        cfg.train.feature_dtype)
    depth = cache.depth
    every = [list(a) for a in itertools.product(range(model.n_actions), repeat=depth)]
    theta = {k: v.detach() for k, v in model.theta().items()}
    picks: dict[str, list] = {"random trajectory": [], "lowest IFGA": [],
                              "lowest adapted loss": [], "the model's policy": []}
    rhos, same = [], 0
    n = min(tasks or cache.num_tasks, cache.num_tasks)
    for t in tqdm(range(n), desc="test tasks"):
        ifga, loss, dets = [], [], []
        for acts, frames, g_ada, cost in every_trajectory(model, cache, t, chunk):
            ifga.append(cost)
            with torch.no_grad():
                adapted = model.hooks.step(theta, g_ada, model.cfg.adapt.alpha)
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
                TaskFrames(own.memory, own.ref, own.targets)))[0])
    print(f"{run}: {n} test tasks x {len(every)} trajectories")
    print(f"  Spearman rank correlation of IFGA and adapted loss: mean {np.mean(rhos):.3f}, "
          f"median {np.median(rhos):.3f}; same best trajectory in {same}/{n} tasks")
    scorer, scenes = Scorer(store), f"{store.root.name}/test"
    result.rows.append(row(f"{run}: Spearman correlation of IFGA and adapted loss, mean",
                           scenes, "rank correlation", float(np.mean(rhos))))
    result.rows.append(row(f"{run}: tasks whose best trajectories agree", scenes, "share",
                           same / n))
    print("  frame-0 metrics after adapting along the trajectory picked by:")
    for name, dets in picks.items():
        m = scorer.metrics(to_coco_results(dets, [t + 1 for t in range(n)]), n)
        result.rows.extend(row(f"{run}: {name}", scenes, k, m[k]) for k in ("AP", "AP50", "AP75"))
        print(f"    {name:22s} AP {m['AP']:.3f}  AP50 {m['AP50']:.3f}  AP75 {m['AP75']:.3f}")


def measure(runs: list[str], tasks: int, chunk: int) -> Result:
    """Both costs of every trajectory of each run's first ``tasks`` test tasks (0: all),
    scored ``chunk`` trajectories at a time; the result of :func:`costs`."""
    result = new_result("trajectory_costs", runs)
    for run in runs:
        costs(run, tasks, chunk, result)
    return result


def main(argv: list[str] | None = None) -> None:
    ap = parser("trajectory_costs", __doc__, "run", "tasks", "out", "threads", run=...,
                tasks=100)
    ap.add_argument("--chunk", type=int, default=64)
    args = setup(ap.parse_args(argv))
    result = measure(args.run, args.tasks, args.chunk)
    print(f"wrote {write_result(result, out_path(args, 'test'))}")


if __name__ == "__main__":
    main()
