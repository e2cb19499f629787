"""Benchmark the Interactron meta-step (Algorithm 1, second order) three ways, and inference.

    python benchmarks/meta_step.py [--config configs/cpu.yaml] [--detector DIR] [--threads 1]
        [--steps 3]

Needs the preset's store; the detector is the shipped one unless ``--detector`` names another
(its feature cache is built if missing).
1. ours: frames read from the feature cache, the B tasks of a batch vmapped;
2. ours, looped: the same cache, one task at a time (isolates what batching gives);
3. the authors' way: each task's frames decoded from the store and the frozen backbone +
   encoder run in all three detector passes (learned loss, θ's loss, φ's loss), tasks in a
   Python loop. All three compute the same gradients (checked below).
Also the latency of adaptive inference on one episode from raw frames (encode + one inner
step + frame-0 detection) and from the cache.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np
import torch

from interactron.config import load_config
from interactron.data.datasets import batch_indices
from interactron.evaluation import trajectory_rng
from interactron.methods.base import flat, frame
from interactron.train import prepare


def grads_of(method, loss_theta, loss_phi, w_theta: float = 1.0, w_phi: float = 1.0
             ) -> list[torch.Tensor]:
    """θ's gradient of ``loss_theta`` and φ's of ``loss_phi``, scaled by the weights."""
    theta, phi = list(method.theta().values()), list(method.supervisor.parameters())
    g_t = torch.autograd.grad(loss_theta, theta, retain_graph=True)
    g_p = torch.autograd.grad(loss_phi, phi, allow_unused=True)
    return [w_theta * g_t[i] for i in range(len(theta))] + [
        w_phi * g if g is not None else torch.zeros_like(p) for g, p in zip(g_p, phi,
                                                                            strict=True)]


def box_weights(targets: list[list[dict]], n: int, m: int) -> tuple[float, float]:
    """A task's share of the batch's frame-0 boxes and of all its boxes: the set loss is
    normalised by the batch's box count, so per-task gradients are weighted by these."""
    return (max(len(targets[0]["labels"]), 0) / max(n, 1),
            sum(len(f["labels"]) for f in targets) / max(m, 1))


def outer_losses(method, frames) -> tuple[torch.Tensor, torch.Tensor]:
    """Lines 12-15 of Algorithm 1: the inner step (second order), then θ's loss on f₀ and φ's
    on every frame."""
    from interactron.methods.base import flat, frame

    theta_i = method.adapt(method.theta(), frames, create_graph=True)
    out = method.decode(theta_i, frames, per_task=True)
    return (method.detection_loss(frame(out, 0), [f[0] for f in frames.targets]),
            method.detection_loss(flat(out), [f for t in frames.targets for f in t]))


def ours(method, cache, tasks, states) -> list[torch.Tensor]:
    return grads_of(method, *outer_losses(method, cache.gather(tasks, states)))


def totals(targets: list[list[dict]]) -> tuple[int, int]:
    return (sum(len(t[0]["labels"]) for t in targets),
            sum(len(f["labels"]) for t in targets for f in t))


def ours_looped(method, cache, tasks, states) -> list[torch.Tensor]:
    total = None
    n, m = totals(cache.gather(tasks, states).targets)
    for t, s in zip(tasks, states, strict=True):
        frames = cache.gather([t], [s])
        g = grads_of(method, *outer_losses(method, frames), *box_weights(frames.targets[0], n, m))
        total = g if total is None else [a + b for a, b in zip(total, g, strict=True)]
    return total


def authors_way(method, store, tasks, states, n: int, m: int, images=None, targets=None
                ) -> list[torch.Tensor]:
    """``n``, ``m``: the batch's frame-0 and total box counts (the loss normalisers).
    ``images``/``targets`` (one (F, H, W, 3) uint8 array and F targets a task): synthetic
    frames instead of the store's (benchmarks/cpu_time.py, at the paper size)."""
    from interactron.data.datasets import target_from_frame

    total = None
    for i, t in enumerate(tasks):
        if images is not None:
            frames, goals = images[i], targets[i]
        else:
            task = store.task("train", t)
            fr = [task.frame(k) for k in states[i]]  # decoded from the store each step
            frames = np.stack([f.rgb for f in fr])
            goals = [target_from_frame(f, store.image_size) for f in fr]
        theta_i = method.adapt(method.theta(), method.encode_frames(frames),  # pass 1
                                create_graph=True)
        first = method.encode_frames(frames[:1])  # pass 2: frame 0 again
        out0 = method.decode(theta_i, first, per_task=True)
        loss_theta = method.detection_loss(frame(out0, 0), goals[:1])
        out = method.decode(theta_i, method.encode_frames(frames), per_task=True)  # pass 3
        loss_phi = method.detection_loss(flat(out), goals)
        g = grads_of(method, loss_theta, loss_phi, *box_weights(goals, n, m))
        total = g if total is None else [a + b for a, b in zip(total, g, strict=True)]
    return total


def timed(fn, repeats: int) -> tuple[float, object]:
    best, out = float("inf"), None
    for _ in range(repeats):
        t = time.perf_counter()
        out = fn()
        best = min(best, time.perf_counter() - t)
    return best, out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--config", default=str(Path(__file__).parents[1] / "configs" / "cpu.yaml"))
    ap.add_argument("--detector", default=str(Path(__file__).parents[1] / "checkpoints" / "cpu"
                                              / "detector"), help="the pretrained detector")
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--steps", type=int, default=3, help="repeats; the best is reported")
    args = ap.parse_args()
    cfg = load_config(args.config, [f"train.threads={args.threads}",
                                    f"train.detector={args.detector}"])
    torch.set_num_threads(args.threads)
    method, store, cache, _ = prepare(cfg, "interactron-rand", progress=True)
    method.train()
    b = cfg.train.batch_size
    tasks = batch_indices(0, b, cache.num_tasks, cfg.seed)
    states = [method.trajectory(cache.tree(t), cache.depth, trajectory_rng(0, t)) for t in tasks]
    print(f"{args.config}: batch {b} tasks x {cache.depth + 1} frames, {args.threads} thread(s), "
          f"supervisor {cfg.supervisor.layers}x{cfg.supervisor.width}, "
          f"{sum(p.numel() for p in method.theta().values()) / 1e6:.2f} M adapted parameters")
    counts = totals(cache.gather(tasks, states).targets)
    rows = []
    for name, fn in (("ours (cache + vmap)", lambda: ours(method, cache, tasks, states)),
                     ("ours, tasks looped", lambda: ours_looped(method, cache, tasks, states)),
                     ("authors' way", lambda: authors_way(method, store, tasks, states, *counts))):
        secs, grads = timed(fn, args.steps)
        rows.append((name, secs, grads))
        print(f"  {name:22s} {secs / b:.3f} s/task  {b / secs:5.1f} tasks/s", flush=True)
    ref = rows[0][2]
    for name, _, grads in rows[1:]:
        num = torch.sqrt(sum(((a - c) ** 2).sum() for a, c in zip(grads, ref, strict=True)))
        den = torch.sqrt(sum((c ** 2).sum() for c in ref))
        print(f"  {name}: gradient differs from ours by {float(num / den):.1e} (relative L2; "
              "the authors' way reads fp32 images, ours the fp16 cache)")
    print(f"  speed-up over the authors' way: {rows[2][1] / rows[0][1]:.1f}x "
          f"(batching alone: {rows[1][1] / rows[0][1]:.1f}x)")
    method.eval()
    task = store.task("test", 0)
    s = method.trajectory(task.transitions, cache.depth, trajectory_rng(0, 0))
    images = [task.frame(k).rgb for k in s]
    secs, _ = timed(lambda: method.detect(images), 5)
    frames = cache.gather([0], [s])
    with torch.no_grad():
        secs_c, _ = timed(lambda: method.predict(frames), 5)
    print(f"  adaptive inference, one episode: {1000 * secs:.1f} ms from raw frames, "
          f"{1000 * secs_c:.1f} ms from the cache")


if __name__ == "__main__":
    main()
