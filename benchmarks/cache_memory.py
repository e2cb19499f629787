"""Resident memory of a feature-cache build: RssAnon before and after building one split's
cache of a store, with a detector copied to a scratch folder so that nothing existing is
reused or touched, and with the freed memory released as the build now does, or not.

    python benchmarks/cache_memory.py --store data/cpu_val [--split test] [--no-release]

Measured on data/cpu_val's 21,548 test frames, one thread, 2026-12-18 (RssAnon after the
build; 0.17 GB before): with a copy of a study's detector (runs/study-headroom/detector, the
shipped one exported beside a study, which `reproduce` builds its caches with) 3.28-3.96 GB
without the releases and 0.78-0.79 GB with them; with checkpoints/cpu/detector 1.15 GB
without and 0.78 GB with them; 89-91 frames/s in every case. How much stays resident without
the releases depends on the allocation pattern, not on the frames alone: a 7-frame store's
training split (133,028 frames) left 16.5 GB with the study's detector.
"""

from __future__ import annotations

import argparse
import os
import shutil
import tempfile
import time
from pathlib import Path

os.environ.setdefault("OMP_NUM_THREADS", "1")


def anon_gb() -> float:
    """This process's anonymous resident memory, GB."""
    return int(Path("/proc/self/status").read_text().split("RssAnon:")[1].split()[0]) / 1e6


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--store", default="data/cpu_val")
    ap.add_argument("--split", default="test")
    ap.add_argument("--detector", default="checkpoints/cpu/detector")
    ap.add_argument("--no-release", action="store_true",
                    help="build as before: freed memory left inside malloc")
    args = ap.parse_args()

    with tempfile.TemporaryDirectory() as tmp:
        os.environ["INTERACTRON_CACHE"] = str(Path(tmp) / "cache")  # no shared cache reused
        import torch

        torch.set_num_threads(1)
        from interactron.checkpoint import load_detector
        from interactron.data import features
        from interactron.data.store import Store

        if args.no_release:
            features.release_freed_memory = lambda: False
        det = Path(tmp) / "detector"
        shutil.copytree(args.detector, det, ignore=shutil.ignore_patterns("features"))
        store = Store(args.store)
        model = load_detector(det)[0]
        before, start = anon_gb(), time.perf_counter()
        cache = features.build_cache(model, det, store, args.split, progress=False)
        seconds = time.perf_counter() - start
        frames = len(cache.memory)
        print(f"{args.store} {args.split}: {frames} frames in {seconds:.0f} s "
              f"({frames / seconds:.1f} frames/s); RssAnon {before:.2f} GB before, "
              f"{anon_gb():.2f} GB after ({'not ' if args.no_release else ''}released)")


if __name__ == "__main__":
    main()
