"""Gradient alignment: does a learned loss's step point where frame 0's true gradient points?

    python benchmarks/gradient_alignment.py --run RUN [RUN ...] [--store data/cpu_val]
        [--split test] [--tasks 200]

For each task (its trajectory drawn as the evaluator draws it), the cosine between the
learned loss's θ-gradient ∇θ L_ada^φ(θ, F) and the true frame-0 gradient ∇θ L_det(θ, f₀)
(which reads the labels), over every adapted θ tensor, and the same for the class head
alone (where the oracle step's gain lives, docs/headroom.md (a)), and the frame-0 detection
loss that the learned step gains, beside what one step along the true gradient at the same α
gains. Printed per run: each mean over tasks with its bootstrap 95 % interval. ``--split train`` scores the run's own training
tasks (how well it fits), the default test split of ``--store`` unseen scenes (how well that
carries over). A cosine of 1 is the oracle's direction; 0, a step orthogonal to it.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np
import torch

from interactron.checkpoint import detector_of
from interactron.data.features import build_cache
from interactron.data.store import Store
from interactron.methods import load_method
from interactron.metrics import trajectory_rng


def frame0_losses(model, theta: dict, frames) -> torch.Tensor:
    """L_det on frame 0 of each task (B,) of the detectors ``theta`` (leading dim B)."""
    from interactron.methods.base import first_frame, frame, task_slice

    with torch.no_grad():
        out = frame(model.decode(theta, first_frame(frames), per_task=True), 0)
        return torch.stack([model.detection_loss(task_slice(out, i), [f[0]])
                            for i, f in enumerate(frames.targets)])


def cosines(model, cache, tasks: list[int], seed: int, batch: int = 16
            ) -> tuple[np.ndarray, ...]:
    """Per task: cos(∇θ L_ada, ∇θ L_det(f₀)) over all of θ and over the class head only, and
    the frame-0 loss gained by the learned step and by the true-gradient step at the same α."""
    every, head, gain, oracle = [], [], [], []
    theta = {k: v.detach() for k, v in model.theta().items()}
    cls = [k for k in theta if "class" in k]
    for start in range(0, len(tasks), batch):
        ids = tasks[start:start + batch]
        with torch.no_grad():
            states = [model.rollout(cache, t, trajectory_rng(seed, t)) for t in ids]
        frames = cache.gather(ids, states)
        g_ada = model.inner_gradients(theta, frames, create_graph=False)
        g_det = model.detection_gradients(frames)
        every.append(model.gradient_cosine(g_ada, g_det).detach())
        b = len(ids)
        base = frame0_losses(model, {k: v.expand(b, *v.shape) for k, v in theta.items()},
                             frames)
        gain.append(base - frame0_losses(model, model.inner_step(theta, g_ada), frames))
        oracle.append(base - frame0_losses(model, model.inner_step(theta, g_det), frames))
        head.append(model.gradient_cosine({k: g_ada[k] for k in cls},
                                          {k: g_det[k] for k in cls}).detach())
    return tuple(torch.cat(x).numpy() for x in (every, head, gain, oracle))


def interval(x: np.ndarray, n: int = 1000) -> str:
    """Mean with its bootstrap 95 % interval over tasks."""
    rng = np.random.default_rng(0)
    means = x[rng.integers(0, len(x), (n, len(x)))].mean(1)
    lo, hi = np.percentile(means, [2.5, 97.5])
    return f"{x.mean():+.3f} [{lo:+.3f}, {hi:+.3f}]"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--run", nargs="+", required=True, help="trained learned-loss runs")
    ap.add_argument("--store", default=None, help="store (default: each run's own)")
    ap.add_argument("--split", default="test", choices=("train", "test"))
    ap.add_argument("--tasks", type=int, default=200, help="the first N tasks of the split")
    args = ap.parse_args()
    torch.set_num_threads(1)
    for run in args.run:
        model = load_method(run)
        model.eval()
        store = Store(args.store or model.cfg.store)
        cache = build_cache(model.detector, detector_of(run), store, args.split,
                            model.cfg.train.feature_dtype, progress=False)
        tasks = list(range(min(args.tasks, cache.num_tasks)))
        every, head, gain, oracle = cosines(model, cache, tasks, model.cfg.seed)
        print(f"{Path(run).name:28s} {store.root.name}/{args.split} ({len(tasks)} tasks): "
              f"cos all θ {interval(every)}, class head {interval(head)}; frame-0 loss "
              f"gained: learned step {interval(gain)}, true-gradient step {interval(oracle)}")


if __name__ == "__main__":
    main()
