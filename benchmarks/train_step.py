"""Wall time of whole training steps (batch, method.backward, clipping, Adam), per configuration.

    python benchmarks/train_step.py [--config configs/cpu.yaml] [--method interactron-rand]
        [--threads 1] [--warmup 1] [--steps 6] [--set KEY=VALUE ...] [--variant KEY=VALUE ...]
        [--resume RUN] [--flush-denormal]

Trains ``--warmup + --steps`` steps of ``--method`` from the shipped detector into a temporary
run directory, with every step logged (train.log_every=1), and reads each step's time from the
log: the steps after the warm-up are reported (median, min, max). Each ``--variant`` (one
``KEY=VALUE`` override, or several joined by ``;``) is another configuration timed the same way
after the base one, with its ratio to it; e.g. the cost of a second training store:
    --variant "train.extra_stores=[data/cpu_more]"
The batches differ between configurations (their task pools differ), so compare medians.
``--resume RUN`` times steps that go on from a copy of RUN's last checkpoint instead (RUN is
left untouched; give the ``--set`` options RUN was trained with): whether a trained state
steps slower than a fresh one. ``--flush-denormal`` sets ``torch.set_flush_denormal(True)``.
Run it on an otherwise idle machine: any other busy process slows a step many times over.
"""

from __future__ import annotations

import argparse
import shutil
import statistics
import tempfile
from pathlib import Path

import torch

from interactron.checkpoint import is_finished, read_meta
from interactron.config import load_config
from interactron.runlog import read_log
from interactron.train import train

ROOT = Path(__file__).parents[1]


def step_seconds(log: Path, warmup: int) -> list[float]:
    """Seconds of each logged step after the first ``warmup``, from the log's minutes."""
    at = {r["step"]: r["minutes"] for r in read_log(log) if "loss" in r and "minutes" in r}
    steps = sorted(s for s in at if s > warmup and s - 1 in at)
    return [60 * (at[s] - at[s - 1]) for s in steps]


def time_steps(config: str, method: str, overrides: list[str], warmup: int, steps: int,
               resume: Path | None = None) -> list[float]:
    """Per-step seconds of ``steps`` training steps after ``warmup`` ones, in a fresh run or
    going on from a copy of ``resume``'s last checkpoint."""
    cfg = load_config(config, [f"train.detector={ROOT / 'checkpoints' / 'cpu' / 'detector'}",
                               "train.log_every=1", *overrides])
    with tempfile.TemporaryDirectory(prefix="train_step_") as tmp:
        out, start = Path(tmp) / "run", 0
        if resume is not None:
            shutil.copytree(resume, out, ignore=shutil.ignore_patterns(".lock", "tb"))
            start = read_meta(out)["step"]
        train(cfg, method, out, max_steps=start + warmup + steps, progress=False,
              proceed=resume is not None)  # log_every=1 differs from the run's config
        return step_seconds(out / "log.jsonl", start + warmup)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--config", default=str(ROOT / "configs" / "cpu.yaml"))
    ap.add_argument("--method", default="interactron-rand")
    ap.add_argument("--threads", type=int, default=1, help="torch threads (train.threads)")
    ap.add_argument("--warmup", type=int, default=1, help="untimed steps first")
    ap.add_argument("--steps", type=int, default=6, help="timed steps")
    ap.add_argument("--set", dest="sets", action="append", default=[], metavar="KEY=VALUE",
                    help="override for every configuration (repeatable)")
    ap.add_argument("--variant", action="append", default=[], metavar="KEY=VALUE[;...]",
                    help="another configuration to time against the base (repeatable)")
    ap.add_argument("--resume", type=Path, help="time steps going on from a copy of this run")
    ap.add_argument("--flush-denormal", action="store_true",
                    help="torch.set_flush_denormal(True): subnormal floats become zero")
    args = ap.parse_args()
    if args.steps < 1 or args.warmup < 1:
        ap.error("--steps and --warmup must be at least 1 (the first step builds the graph)")
    if args.resume is not None:  # checked once, before any copy or training
        if not (args.resume / "state.pt").is_file():
            raise SystemExit(f"--resume {args.resume}: no state.pt there; name a run directory "
                             "that has a checkpoint")
        if is_finished(args.resume):
            raise SystemExit(f"--resume {args.resume}: that run has finished; name one whose "
                             "last checkpoint is before its last step")
    base = [f"train.threads={args.threads}", *args.sets]
    torch.set_flush_denormal(args.flush_denormal)
    print(f"{args.config}, {args.method}, {args.threads} thread(s), {args.warmup} warm-up + "
          f"{args.steps} timed steps a configuration"
          + (f", going on from {args.resume}" if args.resume else "")
          + (", flush-denormal" if args.flush_denormal else ""), flush=True)
    medians: list[float] = []
    for name in ["base", *args.variant]:
        extra = [] if name == "base" else [kv.strip() for kv in name.split(";") if kv.strip()]
        secs = time_steps(args.config, args.method, base + extra, args.warmup, args.steps,
                          args.resume)
        if not secs:
            why = ("the resumed run has fewer steps left than --warmup + --steps" if args.resume
                   else "the run ended before the timed steps")
            raise SystemExit(f"no timed steps were logged for {name}: {why}")
        med = statistics.median(secs)
        medians.append(med)
        ratio = "" if name == "base" else f"  x{med / medians[0]:.2f} the base"
        print(f"  {name:40s} median {med:.2f} s/step (min {min(secs):.2f}, max "
              f"{max(secs):.2f}, {len(secs)} steps){ratio}", flush=True)


if __name__ == "__main__":
    main()
