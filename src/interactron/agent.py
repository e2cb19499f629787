"""The live agent: a trained method acting in a running simulator.

An episode resets a scene at a start view (≥ ``collect.min_objects`` objects visible), lets
the method's policy pick each action from the frames seen so far, renders every new frame,
adapts the detector on the episode and detects the objects of the first frame. Nothing is
read from the store: this is how the model would run on a robot.

    from interactron.agent import run_episode
    from interactron.methods import load_method
    episode = run_episode(load_method("runs/cpu/interactron/seed0"), scene=100, seed=0)
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import torch
from torch import Tensor

from interactron.data.collect import find_view
from interactron.data.features import TaskFrames
from interactron.methods.base import Method
from interactron.models.detr.detector import Detector
from interactron.sim import ACTION_NAMES, Action, Observation, Simulator, make_simulator


@dataclass
class Episode:
    """What happened: frames (frame 0 first), actions, frame 0's truth and detections."""

    scene: int
    frames: list[np.ndarray]
    actions: list[int]
    truth: Observation
    adapted: dict[str, Tensor]
    frozen: dict[str, Tensor] | None
    seconds: dict[str, float] = field(default_factory=dict)


@torch.no_grad()
def run_episode(method: Method, scene: int, seed: int = 0, sim: Simulator | None = None,
                frozen: Detector | None = None) -> Episode:
    """One live episode of ``method`` in ``scene``; ``frozen`` also detects on frame 0 alone."""
    cfg = method.cfg
    own = sim is None
    sim = sim or make_simulator(cfg.sim)
    det = method.detector
    timing = {"render": 0.0, "policy": 0.0, "adapt_detect": 0.0}
    try:
        rng = np.random.default_rng([seed, scene])
        t0 = time.perf_counter()
        _, _, first = find_view(sim, scene, rng, cfg)
        timing["render"] += time.perf_counter() - t0
        frames, actions = [first.rgb], []
        encoded: list[TaskFrames] = []  # each frame is encoded once, as it arrives

        def encode(rgb: np.ndarray) -> None:
            encoded.append(method.encode_frames([rgb]))

        def seen() -> TaskFrames:
            ref = None if encoded[0].ref is None else torch.cat([e.ref for e in encoded], 1)
            return TaskFrames(torch.cat([e.memory for e in encoded], 1), ref, [])

        t0 = time.perf_counter()
        encode(first.rgb)
        timing["policy"] += time.perf_counter() - t0
        depth = method.supervisor.frames - 1 if method.moves else 0
        for _ in range(depth):
            t0 = time.perf_counter()
            action = method.next_action(seen(), rng)
            timing["policy"] += time.perf_counter() - t0
            t0 = time.perf_counter()
            sim.step(Action(action))
            rgb = sim.observe().rgb
            timing["render"] += time.perf_counter() - t0
            t0 = time.perf_counter()
            encode(rgb)
            timing["policy"] += time.perf_counter() - t0
            frames.append(rgb)
            actions.append(action)
        t0 = time.perf_counter()
        adapted = det.detections(method.predict(seen()))[0]
        timing["adapt_detect"] = time.perf_counter() - t0
        base = None
        if frozen is not None:
            x = frozen.preprocess(torch.from_numpy(np.ascontiguousarray(first.rgb))[None])
            base = frozen.detections(frozen(x))[0]
        timing["total"] = sum(timing.values())
        return Episode(scene, frames, actions, first, adapted, base, timing)
    finally:
        if own:
            sim.close()


def episode_strip(episode: Episode, categories: list[str], threshold: float, path: str | Path,
                  title: str) -> Path:
    """A PNG like the paper's Fig. 4: frozen vs adapted detections on frame 0, the truth, and
    the frames the agent saw after each action."""
    from interactron.viz import contact_sheet, draw_boxes, draw_detections, draw_truth, save_png

    tiles = []
    if episode.frozen is not None:
        tiles.append(draw_detections(episode.frames[0], episode.frozen, categories, threshold,
                                     "frozen detector"))
    tiles.append(draw_detections(episode.frames[0], episode.adapted, categories, threshold,
                                 "adapted (ours)"))
    truth = episode.truth
    tiles.append(draw_truth(truth.rgb, truth.boxes, truth.categories, categories,
                            "ground truth"))
    for k, (rgb, a) in enumerate(zip(episode.frames[1:], episode.actions, strict=True)):
        tiles.append(draw_boxes(rgb, np.zeros((0, 4)), [], np.zeros(0, int),
                                caption=f"step {k + 1}: {ACTION_NAMES[Action(a)]}"))
    return save_png(contact_sheet(tiles, len(tiles), title), path)
