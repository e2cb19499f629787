"""Benchmark the detector at a preset: training throughput (images/s) and inference latency.

    python benchmarks/detector_speed.py [--config configs/cpu.yaml] [--threads 2] [--steps 20]

Training steps use random images and targets of the preset's size (augmentation and data
loading excluded); inference is one image at a time and a batch of 16, in eval mode.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import torch

from interactron.config import load_config
from interactron.models.detr.criterion import build_criterion
from interactron.models.detr.detector import Detector


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--config", default=str(Path(__file__).parents[1] / "configs" / "cpu.yaml"))
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--steps", type=int, default=20)
    ap.add_argument("--classes", type=int, default=25)
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    cfg = load_config(args.config)
    size, batch = cfg.sim.image_size, cfg.pretrain.batch_size
    torch.manual_seed(0)
    model = Detector(cfg.detector, args.classes, size)
    n_params = sum(p.numel() for p in model.parameters())
    n_adapted = sum(p.numel() for p in model.adapted_parameters().values())
    print(f"{args.config}: {n_params / 1e6:.2f} M parameters ({n_adapted / 1e6:.2f} M adapted), "
          f"{model.grid}x{model.grid} tokens, {args.threads} threads")
    crit = build_criterion(cfg.detector, model.num_classes)
    opt = torch.optim.AdamW(model.parameters(), lr=1e-4, fused=True)
    x = torch.rand(batch, 3, size, size)
    g = torch.Generator().manual_seed(0)
    targets = [{"labels": torch.randint(0, args.classes, (6,), generator=g),
                "boxes": torch.rand(6, 4, generator=g) * 0.4 + 0.1} for _ in range(batch)]
    times = []
    for i in range(args.steps + 2):
        t = time.perf_counter()
        loss, _ = crit(model(x), targets)
        opt.zero_grad()
        loss.backward()
        opt.step()
        if i >= 2:
            times.append(time.perf_counter() - t)
    step = sorted(times)[len(times) // 2]
    print(f"training step, batch {batch}: {1e3 * step:.0f} ms median -> "
          f"{batch / step:.1f} images/s ({1e3 * step / batch:.1f} ms/image)")
    model.eval()
    with torch.no_grad():
        for n in (1, batch):
            xs = x[:n]
            for _ in range(2):
                model.detections(model(xs))
            t = time.perf_counter()
            reps = max(3, 48 // n)
            for _ in range(reps):
                model.detections(model(xs))
            dt = (time.perf_counter() - t) / reps
            print(f"inference, batch {n}: {1e3 * dt:.1f} ms ({1e3 * dt / n:.2f} ms/image)")


if __name__ == "__main__":
    main()
