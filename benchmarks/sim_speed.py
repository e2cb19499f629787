"""Benchmark the embedded simulator and the store at a preset (default: configs/cpu.yaml).

Prints: scene build time, ms/frame and frames/s per core for render + boxes, task collection
time (start-pose search + action tree + rendering), image encoding size/cost, and random-read
latency of one state from the HDF5 store against an .npz alternative.

    python benchmarks/sim_speed.py [--config configs/cpu.yaml] [--frames 300] [--tasks 4]
"""

from __future__ import annotations

import argparse
import os
import tempfile
import time
from pathlib import Path

os.environ.setdefault("OMP_NUM_THREADS", "1")

import numpy as np

from interactron.config import load_config
from interactron.data.collect import Unit, collect_task
from interactron.data.store import (
    FramesFile,
    decode_image,
    encode_image,
    write_frames_file,
)
from interactron.sim import make_simulator, scene_ids


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--config", default=str(Path(__file__).parents[1] / "configs" / "cpu.yaml"))
    ap.add_argument("--frames", type=int, default=300)
    ap.add_argument("--tasks", type=int, default=4)
    args = ap.parse_args()
    cfg = load_config(args.config)
    sim = make_simulator(cfg.sim)
    scenes = scene_ids(cfg.sim, "train")[:5]
    rng = np.random.default_rng(0)

    builds = []
    for s in scenes:
        t = time.perf_counter()
        sim.reset(s, 0)
        builds.append(time.perf_counter() - t)
    resets = []
    for k in range(20):
        t = time.perf_counter()
        sim.reset(scenes[-1], k + 1)
        resets.append(time.perf_counter() - t)
    print(f"scene build: {1e3 * np.median(builds):.0f} ms median; episode re-shuffle: "
          f"{1e3 * np.median(resets):.1f} ms")

    times, objects, obs_list = [], [], []
    per_scene = args.frames // len(scenes)
    for s in scenes:
        sim.reset(s, 1)
        for _ in range(per_scene):
            sim.teleport(sim.sample_pose(rng))
            t = time.perf_counter()
            obs = sim.observe()
            times.append(time.perf_counter() - t)
            objects.append(obs.num_objects)
            if len(obs_list) < 150:
                obs_list.append(obs)
    ms = 1e3 * np.array(times)
    print(f"render + boxes at {cfg.sim.image_size} px: {np.median(ms):.1f} ms median, "
          f"{ms.mean():.1f} ms mean -> {1e3 / ms.mean():.0f} frames/s per core "
          f"(target >= 50); {np.mean(objects):.1f} boxes/frame")

    t = time.perf_counter()
    states = 0
    for i in range(args.tasks):
        frames, _, _ = collect_task(sim, cfg, Unit("train", i, scenes[i % len(scenes)]))
        states += len(frames)
    dt = time.perf_counter() - t
    print(f"task (start search + depth-{cfg.collect.depth} tree): {dt / args.tasks:.2f} s/task, "
          f"{states / args.tasks:.0f} states/task -> {args.tasks / dt:.2f} tasks/s per core")

    for fmt, q in (("jpeg", cfg.collect.image_quality), ("png", 100), ("webp", 90)):
        t = time.perf_counter()
        enc = [encode_image(o.rgb, fmt, q) for o in obs_list]
        te = (time.perf_counter() - t) / len(enc)
        t = time.perf_counter()
        for e in enc:
            decode_image(e)
        td = (time.perf_counter() - t) / len(enc)
        print(f"image {fmt:4s}: {np.mean([len(e) for e in enc]) / 1e3:5.1f} kB/frame, "
              f"encode {1e3 * te:.2f} ms, decode {1e3 * td:.2f} ms")

    with tempfile.TemporaryDirectory() as tmp:
        h5_path, npz_path = Path(tmp) / "task.h5", Path(tmp) / "task.npz"
        write_frames_file(h5_path, obs_list, {}, {}, cfg.collect.image_format,
                          cfg.collect.image_quality)
        blobs = [encode_image(o.rgb, cfg.collect.image_format, cfg.collect.image_quality)
                 for o in obs_list]
        offsets = np.cumsum([0] + [len(b) for b in blobs])
        np.savez(npz_path, images=np.concatenate(blobs), offsets=offsets)
        picks = rng.integers(len(obs_list), size=200)
        t = time.perf_counter()
        for i in picks:
            FramesFile(h5_path).frame(int(i))
        h5_cold = (time.perf_counter() - t) / len(picks)
        f = FramesFile(h5_path)
        t = time.perf_counter()
        for i in picks:
            f.frame(int(i))
        h5_warm = (time.perf_counter() - t) / len(picks)
        t = time.perf_counter()
        for i in picks:
            with np.load(npz_path) as z:
                off = z["offsets"]
                decode_image(z["images"][off[i]:off[i + 1]])
        npz = (time.perf_counter() - t) / len(picks)
        print(f"random state read ({len(obs_list)}-frame file): hdf5 {1e3 * h5_warm:.2f} ms "
              f"(open file) / {1e3 * h5_cold:.2f} ms (reopen each), npz {1e3 * npz:.2f} ms; "
              f"sizes hdf5 {h5_path.stat().st_size / 1e3:.0f} kB, "
              f"npz {npz_path.stat().st_size / 1e3:.0f} kB")
    sim.close()


if __name__ == "__main__":
    main()
