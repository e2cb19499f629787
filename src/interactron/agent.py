"""The live agent: a trained method acting in a running simulator.

An episode resets a scene at a start view (≥ ``collect.min_objects`` objects visible), lets
the method's policy pick each action from the frames seen so far, renders every new frame,
adapts the detector on the episode and detects the objects of the first frame. Nothing is
read from the store: this is how the model would run on a robot.

    from interactron.agent import run_episode
    from interactron.methods import load_method
    episode = run_episode(load_method("runs/cpu/interactron/seed0"), scene=100, seed=0)

A blocked move (the agent walks into a wall or furniture) leaves the agent where it was; the
episode records which moves were blocked, and its lines and pictures say so.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import torch
from PIL import Image
from torch import Tensor

from interactron.config import SimConfig
from interactron.data.collect import find_view
from interactron.frames import TaskFrames
from interactron.methods.base import Method
from interactron.models.detr.detector import Detector
from interactron.sim import (
    ACTION_NAMES,
    Action,
    Observation,
    Simulator,
    make_simulator,
    scene_ids,
)


@dataclass
class Episode:
    """What happened: frames (frame 0 first), actions (and which were blocked), frame 0's
    truth, the method's detections and the frozen detector's (if asked for)."""

    scene: int
    frames: list[np.ndarray]
    actions: list[int]
    truth: Observation
    adapted: dict[str, Tensor]
    frozen: dict[str, Tensor] | None
    seconds: dict[str, float] = field(default_factory=dict)
    blocked: list[bool] = field(default_factory=list)

    def moves(self) -> list[str]:
        """Each action's name, '(blocked)' after those that left the agent in place."""
        return [ACTION_NAMES[Action(a)] + (" (blocked)" if b else "")
                for a, b in zip(self.actions, self.blocked, strict=True)]


def test_scenes(cfg: SimConfig, first: int | None, episodes: int) -> list[int]:
    """The scenes of ``episodes`` episodes from ``first`` (default: the first test scene),
    one a scene, all test scenes; a ValueError names the valid ones otherwise."""
    scenes = scene_ids(cfg, "test")
    span = f"the test scenes are {scenes[0]}..{scenes[-1]}"
    first = scenes[0] if first is None else first
    if first not in scenes:
        kind = "a training scene" if first in scene_ids(cfg, "train") else "no scene"
        raise ValueError(f"scene {first} is {kind}; {span}")
    chosen = scenes[scenes.index(first): scenes.index(first) + episodes]
    if len(chosen) < episodes:
        raise ValueError(f"{episodes} episodes from scene {first} run past the last test "
                         f"scene; {span}")
    return chosen


@torch.no_grad()
def run_episode(method: Method, scene: int, seed: int = 0, sim: Simulator | None = None,
                frozen: Detector | None = None) -> Episode:
    """One live episode of ``method`` in ``scene``; ``frozen`` also detects on frame 0 alone."""
    cfg = method.cfg
    own = sim is None
    sim = sim or make_simulator(cfg.sim)
    det = method.detector
    detect = "adapt_detect" if method.adapts else "detect"
    timing = {"render": 0.0, "policy": 0.0, detect: 0.0}
    try:
        rng = np.random.default_rng([seed, scene])
        t0 = time.perf_counter()
        _, _, first = find_view(sim, scene, rng, cfg)
        timing["render"] += time.perf_counter() - t0
        frames, actions, blocked = [first.rgb], [], []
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
            blocked.append(not sim.step(Action(action)))
            rgb = sim.observe().rgb
            timing["render"] += time.perf_counter() - t0
            t0 = time.perf_counter()
            encode(rgb)
            timing["policy"] += time.perf_counter() - t0
            frames.append(rgb)
            actions.append(action)
        t0 = time.perf_counter()
        adapted = det.detections(method.predict(seen()))[0]
        timing[detect] = time.perf_counter() - t0
        base = None
        if frozen is not None:
            x = frozen.preprocess(torch.from_numpy(np.ascontiguousarray(first.rgb))[None])
            base = frozen.detections(frozen(x))[0]
        timing["total"] = sum(timing.values())
        return Episode(scene, frames, actions, first, adapted, base, timing, blocked)
    finally:
        if own:
            sim.close()


MATCH_IOU = 0.5  # a detection finds a true object of its class at this IoU (AP50's rule)


def found(det: dict[str, Tensor], truth: Observation, threshold: float) -> dict[int, int]:
    """Which true objects of ``truth`` the detections of ``det`` reaching ``threshold`` find:
    detection index -> truth index, by COCO's greedy rule (best score first, each detection
    takes the unmatched object of its class it overlaps most, at IoU >= 0.5)."""
    from interactron.stats import box_iou

    keep = torch.nonzero(det["scores"] >= threshold).flatten().tolist()
    keep.sort(key=lambda d: -float(det["scores"][d]))
    if not keep or not len(truth.boxes):
        return {}
    def xywh(xyxy: np.ndarray) -> np.ndarray:
        return np.concatenate([xyxy[:, :2], xyxy[:, 2:] - xyxy[:, :2]], 1)

    ious = box_iou(xywh(det["boxes"][keep].double().numpy()),
                   xywh(np.asarray(truth.boxes, dtype=float)))
    labels, cats = det["labels"][keep].tolist(), np.asarray(truth.categories).tolist()
    matched: dict[int, int] = {}
    for k, d in enumerate(keep):
        free = [g for g in range(len(cats)) if cats[g] == labels[k]
                and g not in matched.values() and ious[k, g] >= MATCH_IOU]
        if free:
            matched[d] = max(free, key=lambda g: ious[k, g])
    return matched


@dataclass(frozen=True)
class Change:
    """What adapting changed on frame 0 against the frozen detector, at a score threshold:
    the true objects (truth indices) it finds that the frozen detector misses (gained) and
    those the frozen detector finds that it misses (lost); each one's detections that find
    no object (false)."""

    gained: list[int]
    lost: list[int]
    false_frozen: int
    false_adapted: int


def change(episode: Episode, threshold: float) -> Change | None:
    """The :class:`Change` of an episode (None without the frozen detector's detections)."""
    if episode.frozen is None:
        return None
    mine = found(episode.adapted, episode.truth, threshold)
    theirs = found(episode.frozen, episode.truth, threshold)
    kept = {name: int((det["scores"] >= threshold).sum())
            for name, det in (("frozen", episode.frozen), ("adapted", episode.adapted))}
    return Change(sorted(set(mine.values()) - set(theirs.values())),
                  sorted(set(theirs.values()) - set(mine.values())),
                  kept["frozen"] - len(theirs), kept["adapted"] - len(mine))


def change_text(c: Change, cats: list[str], truth: Observation) -> str:
    """'gained shape_sorter; lost nothing; false detections 1 -> 0'."""
    gained, lost = (", ".join(cats[truth.categories[g]] for g in idx) or "nothing"
                    for idx in (c.gained, c.lost))
    return f"gained {gained}; lost {lost}; false detections {c.false_frozen} -> {c.false_adapted}"


def episode_lines(episode: Episode, method: Method, threshold: float) -> list[str]:
    """What an episode did and found, as printed lines: the moves (blocked ones marked) and
    times, the frozen detector's and the method's detections, the truth."""
    from interactron.viz import detection_labels

    cats = method.categories
    lines = [f"scene {episode.scene}: actions {', '.join(episode.moves()) or 'none'}; "
             + ", ".join(f"{n} {1000 * v:.0f} ms" for n, v in episode.seconds.items())]
    for title, det in (("frozen detector", episode.frozen), (method.name, episode.adapted)):
        if det is not None:
            named = detection_labels(det, cats, threshold)[1]
            lines.append(f"  {title}: {', '.join(named) or 'nothing'} (>= {threshold})")
    c = change(episode, threshold)
    if c is not None:  # true objects at IoU 0.5, as AP50 counts them
        lines.append(f"  {method.name} vs frozen: {change_text(c, cats, episode.truth)}")
    lines.append(f"  ground truth: {', '.join(sorted(cats[c] for c in episode.truth.categories))}")
    return lines


def episode_tiles(episode: Episode, method: Method, threshold: float) -> list[Image.Image]:
    """One row of a picture like the paper's Fig. 4: frame 0 with the frozen detector's
    detections, then the method's (labelled by what it does), the truth, and the frame seen
    after each action (blocked moves marked)."""
    from interactron.viz import detection_labels, draw_boxes, draw_detections, draw_truth

    cats, first, truth = method.categories, episode.frames[0], episode.truth
    tiles = []
    if episode.frozen is not None:
        tiles.append(draw_detections(first, episode.frozen, cats, threshold,
                                     f"scene {episode.scene}: frozen detector"))
    c = change(episode, threshold)
    if c is None:
        tiles.append(draw_detections(first, episode.adapted, cats, threshold,
                                     f"{method.name}: {method.does}"))
    else:  # what adapting gained drawn thick, what it lost dashed where the object is
        keep, labels = detection_labels(episode.adapted, cats, threshold)
        index = torch.nonzero(keep).flatten().tolist()
        gained = {d for d, g in found(episode.adapted, truth, threshold).items()
                  if g in c.gained}
        boxes = [episode.adapted["boxes"][index].numpy(), truth.boxes[c.lost]]
        tiles.append(draw_boxes(
            first, np.concatenate(boxes).reshape(-1, 4),
            [f"+{t}" if d in gained else t for d, t in zip(index, labels, strict=True)]
            + [f"lost {cats[truth.categories[g]]}" for g in c.lost],
            np.concatenate([episode.adapted["labels"][index].numpy(),
                            truth.categories[c.lost]]).astype(int),
            caption=f"{method.name}: {method.does}\nvs frozen: {len(c.gained)} gained (+), "
                    f"{len(c.lost)} lost, false {c.false_frozen} -> {c.false_adapted}",
            styles=["thick" if d in gained else "solid" for d in index]
            + ["dashed"] * len(c.lost)))
    tiles.append(draw_truth(truth.rgb, truth.boxes, truth.categories, cats, "ground truth"))
    for k, (rgb, move) in enumerate(zip(episode.frames[1:], episode.moves(), strict=True)):
        tiles.append(draw_boxes(rgb, np.zeros((0, 4)), [], np.zeros(0, int),
                                caption=f"step {k + 1}: {move}"))
    return tiles


def episodes_sheet(episodes: list[Episode], method: Method, threshold: float,
                   path: str | Path, title: str) -> Path:
    """A PNG with one row (:func:`episode_tiles`) per episode."""
    from interactron.viz import contact_sheet, save_png

    rows = [episode_tiles(ep, method, threshold) for ep in episodes]
    return save_png(contact_sheet([t for row in rows for t in row], len(rows[0]), title), path)
