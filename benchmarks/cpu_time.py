"""CPU time of a meta-step at the paper's size, of a training step at the CPU preset and of an
adaptive episode: the three speed goals, the authors' way and this project's side by side.

    python benchmarks/cpu_time.py --goals 2,3             # CPU preset: a few minutes
    python benchmarks/cpu_time.py --goals 1 --repeats 1   # paper size: ~5 min a repeat, 7 GiB
    python benchmarks/cpu_time.py --goals 3 --bf16        # goal 3, also under bf16 autocast

Weights are random and tasks synthetic (as in device_smoke.py): no data is needed, except the
shipped checkpoint for goal 3. Every figure is CPU time (user + system) from getrusage, with
the kernel's share (system time), minor page faults and the peak resident set; wall time is
printed too but is only meaningful on an idle machine. Each implementation of goals 1 and 2
runs in its own process (so that its peak memory is its own), one warm-up step then the timed
ones; repeats alternate between the implementations.

1. paper size (configs/paper.yaml: 2055 supervisor tokens, width 512, 4 layers, dropout 0.1;
   DETR-R50 DC5 at 300 px, 1235 classes), interactron-rand meta-step of one task:
   ``authors``  the in-repo emulation of the authors' step (benchmarks/meta_step.py's
                authors_way): each pass (learned loss, θ's loss, φ's loss) runs the frozen
                backbone + encoder on the frames again, tasks in a Python loop;
   ``fast``     this project's: the fused attention, the plain-autograd inner step,
                allocator.keep_freed_memory. (The written-out implementation it replaced was
                measured beside it at commit 1da0170: docs/speed.md.)
2. CPU preset (configs/cpu.yaml), 16 tasks a step: meta_step.py's "ours" (the inner step, the
   outer losses and the gradients of θ and φ, interactron-rand), and Interactron.backward
   (with the policy), on 1 and 2 threads: tasks/s. ``first-order`` is Interactron.backward
   with θ's outer gradient first order and φ's second order (options.theta_first_order, the
   authors' form).
3. CPU preset, adaptive inference of one episode of the shipped interactron checkpoint without
   rendering: encode each frame as it arrives, 4 policy steps, the inner step, frame-0
   detection (one thread).

Each goal also prints what it asks of the arithmetic: the matrix products and convolutions a
step runs (FLOPs counted by torch's FlopCounterMode in one more, untimed step), the rate they
must run at to meet the goal, and that rate against this core's float32 peak (the best of five
2048³ products on one thread). Element-wise work is not counted, so a goal that needs more
than the peak cannot be met by any kernels for the same products.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import resource
import subprocess
import sys
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np
import torch

ROOT = Path(__file__).resolve().parents[1]
# device_smoke and meta_step are imported from this script's folder, which Python puts first
# on the path of a script (and of the workers, which run this file)


def usage() -> dict[str, float]:
    r = resource.getrusage(resource.RUSAGE_SELF)
    return {"user": r.ru_utime, "sys": r.ru_stime, "faults": r.ru_minflt,
            "wall": time.perf_counter()}


def delta(a: dict[str, float], b: dict[str, float], per: int) -> dict[str, float]:
    d = {k: (b[k] - a[k]) / per for k in a}
    d["cpu"] = d["user"] + d["sys"]
    return d


def build(preset: str, method_name: str, tasks: int, overrides: list[str] | None = None):
    from device_smoke import N_CLASSES, PRESETS, batch

    from interactron.config import load_config
    from interactron.methods import build_method
    from interactron.models.detr.detector import Detector
    from interactron.pretrain import build_criterion

    cfg = load_config(ROOT / PRESETS[preset], overrides)
    torch.manual_seed(0)
    det = Detector(cfg.detector, N_CLASSES, cfg.sim.image_size)
    method = build_method(method_name, cfg, det, build_criterion(cfg.detector, N_CLASSES),
                          cfg.collect.depth + 1, tasks).train()
    return cfg, method, batch(method, cfg, tasks, torch.device("cpu"))


def worker(goal: str, impl: str, threads: int, tasks: int, steps: int, what: str) -> None:
    """One implementation in this process: a warm-up step, then ``steps`` timed ones."""
    from meta_step import grads_of, outer_losses

    from interactron.allocator import keep_freed_memory

    torch.set_num_threads(threads)
    if impl in ("fast", "first-order"):
        keep_freed_memory()
    preset = "paper" if goal == "1" else "cpu"
    method_name = "interactron" if what == "backward" else "interactron-rand"
    # first-order: θ's outer gradient first order, φ's second (the authors' form)
    first = ["options.theta_first_order=true"] if impl == "first-order" else None
    cfg, method, frames = build(preset, method_name, tasks, first)
    rng = np.random.default_rng(0)
    if impl == "authors":
        from meta_step import authors_way, totals

        size = cfg.sim.image_size
        g = torch.Generator().manual_seed(1)
        images = [torch.randint(0, 256, (cfg.collect.depth + 1, size, size, 3), generator=g,
                                dtype=torch.uint8).numpy() for _ in range(tasks)]
        counts = totals(frames.targets)

        def step() -> None:
            authors_way(method, None, list(range(tasks)), None, *counts,
                        images=images, targets=frames.targets)
    elif what == "backward":
        def step() -> None:
            method.zero_grad(set_to_none=True)
            method.backward(frames, rng)
    else:
        def step() -> None:
            grads_of(method, *outer_losses(method, frames))
    runs = []
    for i in range(steps + 1):
        a = usage()
        step()
        if i:  # the first is warm-up
            runs.append(delta(a, usage(), tasks))
    out = {k: float(np.median([r[k] for r in runs])) for k in runs[0]}
    out["peak_gib"] = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 2**20
    out["gflop"] = products(step) / tasks / 1e9  # one more step, untimed: its products
    print("RESULT " + json.dumps(out), flush=True)


def products(run: Callable[[], object]) -> float:
    """FLOPs of the matrix products and convolutions ``run`` does (torch's FlopCounterMode:
    element-wise work is not counted, so these / the peak rate bound any kernels' time below)."""
    from torch.utils.flop_counter import FlopCounterMode

    with FlopCounterMode(display=False) as counter:
        run()
    return float(counter.get_total_flops())


def product_peak(threads: int = 1, n: int = 2048, repeats: int = 5) -> float:
    """This machine's float32 product rate, GFLOP/s: the best of ``repeats`` n³ products
    (a large sgemm, the fastest kernel torch has here) on ``threads`` threads."""
    before = torch.get_num_threads()
    torch.set_num_threads(threads)
    a, b = torch.randn(n, n), torch.randn(n, n)
    a @ b  # warm-up
    best = float("inf")
    for _ in range(repeats):
        t = time.perf_counter()
        a @ b
        best = min(best, time.perf_counter() - t)
    torch.set_num_threads(before)
    return 2 * n**3 / best / 1e9


def bound(what: str, gflop: float, seconds: float, peak: float, per: str = "a task") -> str:
    """One line: what the goal ``what`` (``seconds`` CPU-s ``per``) asks of this core, where
    the products are ``gflop`` GFLOP ``per`` and the fastest product runs ``peak`` GFLOP/s."""
    need = gflop / seconds
    return (f"  {what}: {seconds:.4g} CPU-s {per} needs {need:.0f} GFLOP/s of products "
            f"({gflop:.4g} GFLOP {per}), {need / peak:.2f}x this core's peak of {peak:.0f}; "
            f"at the peak the products alone take {gflop / peak:.4g} s")


def spawn(goal: str, impl: str, threads: int, tasks: int, steps: int, what: str
          ) -> dict[str, float]:
    cmd = [sys.executable, __file__, "--worker", goal, impl, str(threads), str(tasks),
           str(steps), what]
    res = subprocess.run(cmd, capture_output=True, text=True, check=False,
                         env={**__import__("os").environ, "OMP_NUM_THREADS": str(threads)})
    for line in res.stdout.splitlines():
        if line.startswith("RESULT "):
            return json.loads(line[7:])
    raise RuntimeError(f"{' '.join(cmd)} failed:\n{res.stderr[-3000:]}")


def row(name: str, r: dict[str, float], base: dict[str, float] | None) -> str:
    ratio = f"{base['cpu'] / r['cpu']:5.2f}x" if base else "    - "
    rate = f"{r['gflop'] / r['cpu']:7.1f}" if "gflop" in r else f"{'-':>7s}"
    return (f"  {name:34s} {r['cpu']:8.3f} {r['sys']:7.3f} {r['wall']:8.3f} "
            f"{r['faults'] / 1e3:9.1f} {r['peak_gib']:6.2f}  {1 / r['cpu']:7.2f} {rate}  "
            f"{ratio}")


HEADER = (f"  {'per task':34s} {'CPU s':>8s} {'sys s':>7s} {'wall s':>8s} {'k faults':>9s} "
          f"{'GiB':>6s}  {'tasks/s':>7s} {'GFLOP/s':>7s}  speed-up (CPU)")


def median_runs(results: list[dict[str, float]]) -> dict[str, float]:
    return {k: float(np.median([r[k] for r in results])) for k in results[0]}


def goal1(args: argparse.Namespace) -> None:
    print(f"goal 1: paper size, interactron-rand meta-step of {args.paper_tasks} task(s), "
          f"{args.threads} thread(s), {args.paper_steps} timed step(s) after a warm-up")
    impls = ("authors", "fast")
    res: dict[str, list] = {k: [] for k in impls}
    for _ in range(args.repeats):
        for impl in impls:
            res[impl].append(spawn("1", impl, args.threads, args.paper_tasks, args.paper_steps,
                                   "meta"))
            print(f"    {impl}: {res[impl][-1]['cpu']:.1f} CPU-s a task", flush=True)
    med = {k: median_runs(v) for k, v in res.items()}
    print(HEADER)
    for impl in impls:
        print(row(impl, med[impl], med["authors"] if impl != "authors" else None))
    print(bound("5x the authors'", med["fast"]["gflop"], med["authors"]["cpu"] / 5,
                product_peak(args.threads)), flush=True)


def goal2(args: argparse.Namespace) -> None:
    print("goal 2: CPU preset, 16 tasks a step")
    peak = product_peak(1)
    for what in ("meta", "backward"):
        for threads in (1, 2):
            res: dict[str, list] = {"fast": []}
            if what == "backward":  # θ first order (options.theta_first_order)
                res["first-order"] = []
            for _ in range(args.repeats):
                for impl in res:
                    res[impl].append(spawn("2", impl, threads, 16, args.cpu_steps, what))
            med = {k: median_runs(v) for k, v in res.items()}
            label = ("meta_step.py 'ours' (interactron-rand)" if what == "meta"
                     else "Interactron.backward (with policy)")
            print(f" {label}, {threads} thread(s):")
            print(HEADER)
            for impl in res:
                print(row(impl, med[impl], med["fast"] if impl != "fast" else None))
            if threads == 1:
                for impl in res:
                    print(bound(f"{impl}'s own time", med[impl]["gflop"], med[impl]["cpu"],
                                peak), flush=True)


def goal3(args: argparse.Namespace) -> None:
    from interactron.frames import TaskFrames
    from interactron.methods import load_method

    torch.set_num_threads(1)
    model = load_method(ROOT / "checkpoints" / "cpu" / "interactron").eval()
    size = model.detector.image_size
    rng = np.random.default_rng(1)
    frames = [rng.integers(0, 256, (size, size, 3), dtype=np.uint8) for _ in range(5)]

    def episode(clock: Callable[[], float] = time.process_time
                ) -> tuple[dict[str, float], list[int], torch.Tensor]:
        """One episode; what ``clock`` counts (CPU seconds, or products done) in each part."""
        t = {"encode": 0.0, "policy": 0.0, "adapt+detect": 0.0}
        enc, actions = [], []
        with torch.no_grad():
            for i, rgb in enumerate(frames):
                t0 = clock()
                enc.append(model.encode_frames([rgb]))
                t["encode"] += clock() - t0
                t0 = clock()
                seen = TaskFrames(torch.cat([e.memory for e in enc], 1),
                                  torch.cat([e.ref for e in enc], 1), [])
                if i < len(frames) - 1:
                    actions.append(model.next_action(seen, np.random.default_rng(0)))
                t["policy"] += clock() - t0
            t0 = clock()
            det = model.detector.detections(model.predict(seen))[0]
            t["adapt+detect"] += clock() - t0
        t["total"] = sum(t.values())
        return t, actions, det["scores"]

    impls = [("fast", contextlib.nullcontext)]
    if args.bf16:  # the fast path under CPU autocast: bf16 products where the CPU has them
        impls.append(("fast+bf16", lambda: torch.autocast("cpu", dtype=torch.bfloat16)))
    res: dict[str, list] = {name: [] for name, _ in impls}
    outs = {}
    for i in range(args.episodes + 1):
        for impl, ctx in impls:
            with ctx():
                t, actions, scores = episode()
            if i:
                res[impl].append(t)
            outs[impl] = (actions, scores)
    print(f"goal 3: adaptive inference, one episode (5 frames, 4 policy steps), shipped "
          f"interactron checkpoint, 1 thread, CPU ms, median of {args.episodes}")
    print(f"  {'':8s} {'encode':>8s} {'policy':>8s} {'adapt+detect':>13s} {'total':>8s}")
    med = {k: {c: 1000 * float(np.median([r[c] for r in v])) for c in v[0]}
           for k, v in res.items()}
    for impl, m in med.items():
        print(f"  {impl:8s} {m['encode']:8.1f} {m['policy']:8.1f} {m['adapt+detect']:13.1f} "
              f"{m['total']:8.1f}")
    print(f"  actions: {outs['fast'][0]}")
    from torch.utils.flop_counter import FlopCounterMode

    with FlopCounterMode(display=False) as counter:  # the fast path's products, by part
        flops = episode(lambda: counter.get_total_flops() / 1e9)[0]
    peak = product_peak(1)
    print("  fast path's products, GFLOP (GFLOP/s): " + ", ".join(
        f"{k} {flops[k]:.3f} ({flops[k] / med['fast'][k] * 1e3:.0f})" for k in flops))
    print(bound("100 ms", flops["total"], 0.1, peak, "an episode"))
    if args.bf16:
        print(f"  bf16 autocast: total {med['fast+bf16']['total'] / med['fast']['total']:.2f}x "
              f"the fast path's time; same actions: {outs['fast+bf16'][0] == outs['fast'][0]}; "
              f"frame-0 scores differ by "
              f"{float((outs['fast+bf16'][1].float() - outs['fast'][1]).abs().max()):.1e}")


def main() -> None:
    if len(sys.argv) > 1 and sys.argv[1] == "--worker":
        goal, impl, threads, tasks, steps, what = sys.argv[2:8]
        worker(goal, impl, int(threads), int(tasks), int(steps), what)
        return
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--goals", default="2,3")
    ap.add_argument("--repeats", type=int, default=2)
    ap.add_argument("--threads", type=int, default=1, help="goal 1's threads")
    ap.add_argument("--paper-tasks", type=int, default=1)
    ap.add_argument("--paper-steps", type=int, default=1)
    ap.add_argument("--cpu-steps", type=int, default=3)
    ap.add_argument("--episodes", type=int, default=7)
    ap.add_argument("--bf16", action="store_true",
                    help="goal 3: also the fast path under bf16 CPU autocast")
    args = ap.parse_args()
    print(f"torch {torch.__version__}, {time.strftime('%Y-%m-%d')}")
    for g in args.goals.split(","):
        {"1": goal1, "2": goal2, "3": goal3}[g](args)


if __name__ == "__main__":
    main()
