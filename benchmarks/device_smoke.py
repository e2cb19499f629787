"""A few minutes on one device: meta-training tasks/s and adaptive-inference latency at the
paper preset next to the CPU preset, and whether bfloat16 autocast is safe for the step.

    python benchmarks/device_smoke.py --device cuda            # on a GPU machine
    python benchmarks/device_smoke.py --device cpu --tasks 2   # here (slow at the paper preset)

Weights are random (nothing is downloaded): speed and memory do not depend on them. Each
preset's detector, supervisor and Interactron method are built from its config; a batch of
``--tasks`` tasks of random frames is encoded once (as the feature cache would hold them),
then the second-order meta-step (Algorithm 1 + IFGA + policy loss) is timed, then one episode
of adaptive inference from raw frames (encode + inner step + frame-0 detection). The autocast
check compares the meta-gradients under bfloat16 autocast with float32 (relative L2 error).
"""

from __future__ import annotations

import argparse
import resource
import sys
import time
from typing import NoReturn

import numpy as np
import torch

from interactron.config import load_config
from interactron.frames import TaskFrames
from interactron.methods import build_method
from interactron.models.detr.criterion import build_criterion
from interactron.models.detr.detector import Detector

PRESETS = {"cpu": "configs/cpu.yaml", "paper": "configs/paper.yaml"}
N_CLASSES = 25  # categories of the data (the paper preset's head has its own 1235)


def sync(device: torch.device) -> None:
    if device.type == "cuda":
        torch.cuda.synchronize(device)


def batch(method, cfg, tasks: int, device: torch.device, seed: int = 0) -> TaskFrames:
    """``tasks`` tasks of random frames through the frozen encoder, with random boxes."""
    det, frames, size = method.detector, cfg.collect.depth + 1, cfg.sim.image_size
    g = torch.Generator().manual_seed(seed)
    images = torch.randint(0, 256, (tasks * frames, size, size, 3), generator=g,
                           dtype=torch.uint8)
    with torch.no_grad():
        enc = det.encode(det.preprocess(images.to(device)))
    mem = enc["memory"].reshape(tasks, frames, *enc["memory"].shape[1:])
    ref = None if "ref" not in enc else enc["ref"].reshape(tasks, frames, *enc["ref"].shape[1:])
    targets = [[{"labels": torch.randint(0, N_CLASSES, (4,), generator=g).to(device),
                 "boxes": (torch.rand(4, 4, generator=g) * 0.3 + 0.2).to(device)}
                for _ in range(frames)] for _ in range(tasks)]
    out = TaskFrames(mem, ref, targets)
    rng = np.random.default_rng(seed)
    out.tasks = list(range(tasks))
    out.actions = [[int(a) for a in rng.integers(0, 4, frames - 1)] for _ in range(tasks)]
    return out


def gradients(method) -> torch.Tensor:
    return torch.cat([p.grad.flatten() for p in method.parameters()
                      if p.requires_grad and p.grad is not None])


def run(preset: str, device: torch.device, tasks: int, steps: int) -> dict[str, float]:
    cfg = load_config(PRESETS[preset])
    torch.manual_seed(0)
    det = Detector(cfg.detector, N_CLASSES, cfg.sim.image_size).to(device)
    method = build_method("interactron", cfg, det, build_criterion(cfg.detector, N_CLASSES),
                          cfg.collect.depth + 1, tasks).to(device).train()
    frames = batch(method, cfg, tasks, device)
    rng = np.random.default_rng(0)
    if device.type == "cuda":
        torch.cuda.reset_peak_memory_stats(device)
    times = []
    for _ in range(steps + 1):  # the first is warm-up (torch.func compiles its transforms)
        method.zero_grad(set_to_none=True)
        sync(device)
        t0 = time.perf_counter()
        method.backward(frames, rng)
        sync(device)
        times.append(time.perf_counter() - t0)
    step = float(np.median(times[1:]))
    reference = gradients(method)
    method.zero_grad(set_to_none=True)
    with torch.autocast(device.type, dtype=torch.bfloat16):
        method.backward(frames, np.random.default_rng(0))
    # same trajectories, same frames: the table already holds these costs, as in step 2+
    amp_error = float((gradients(method).float() - reference).norm() / reference.norm())
    method.eval()
    size = cfg.sim.image_size
    episode = np.random.default_rng(1).integers(0, 256, (cfg.collect.depth + 1, size, size, 3),
                                                dtype=np.uint8)
    lat = []
    for _ in range(4):
        sync(device)
        t0 = time.perf_counter()
        method.detect(list(episode))
        sync(device)
        lat.append(time.perf_counter() - t0)
    peak = (torch.cuda.max_memory_allocated(device) / 2**30 if device.type == "cuda"
            else resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 2**20)
    theta = sum(v.numel() for v in method.theta().values())
    phi = sum(p.numel() for p in method.supervisor.parameters())
    return {"tasks_per_s": tasks / step, "s_per_task": step / tasks,
            "latency_ms": 1000 * float(np.median(lat[1:])), "amp_rel_error": amp_error,
            "peak_gib": peak, "theta_M": theta / 1e6, "phi_M": phi / 1e6,
            "tokens_per_frame": frames.memory.shape[2]}


def fail(message: str) -> NoReturn:
    """End with one line on stderr (exit code 2), as the interactron commands do."""
    print(f"device_smoke.py: error: {message}", file=sys.stderr)
    raise SystemExit(2)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--device", default="cuda" if torch.cuda.is_available() else "cpu",
                    help="cuda (the current GPU) or cpu (default: cuda where torch sees one)")
    ap.add_argument("--presets", default="cpu,paper",
                    help=f"comma list of {', '.join(PRESETS)} (default: both)")
    ap.add_argument("--tasks", type=int, default=8, help="tasks a meta-step")
    ap.add_argument("--steps", type=int, default=3, help="timed meta-steps (after 1 warm-up)")
    ap.add_argument("--threads", type=int, default=1, help="torch threads on the CPU")
    args = ap.parse_args()
    unknown = sorted(set(args.presets.split(",")) - set(PRESETS))
    if unknown:
        fail(f"--presets {args.presets}: no preset {unknown[0]}; choose from "
                 f"{', '.join(PRESETS)}")
    try:
        device = torch.device(args.device)
    except RuntimeError:
        fail(f"--device {args.device}: choose cuda or cpu")
    if device.type == "cuda" and not torch.cuda.is_available():
        build = "a CPU build" if torch.version.cuda is None else f"CUDA {torch.version.cuda}"
        fail(f"--device cuda, but torch {torch.__version__} ({build}) sees no GPU; run it "
                 "where one is, with a CUDA build of torch, or pass --device cpu")
    torch.set_num_threads(args.threads)
    name = torch.cuda.get_device_name(device) if device.type == "cuda" else "CPU"
    print(f"device: {name}; {args.tasks} tasks a step, torch {torch.__version__}")
    print(f"{'preset':>7} {'tokens':>6} {'θ M':>6} {'φ M':>6} {'tasks/s':>8} {'s/task':>7} "
          f"{'infer ms':>9} {'bf16 err':>9} {'peak GiB':>9}")
    for preset in args.presets.split(","):
        r = run(preset, device, args.tasks, args.steps)
        print(f"{preset:>7} {r['tokens_per_frame']:>6} {r['theta_M']:>6.2f} {r['phi_M']:>6.2f} "
              f"{r['tasks_per_s']:>8.2f} {r['s_per_task']:>7.3f} {r['latency_ms']:>9.1f} "
              f"{r['amp_rel_error']:>9.2e} {r['peak_gib']:>9.2f}", flush=True)


if __name__ == "__main__":
    main()
