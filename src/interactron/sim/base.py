"""The simulator interface the rest of interactron sees: poses, actions, observations.

Backends (the embedded pybullet one, AI2-THOR) implement :class:`Simulator`; nothing here
knows about learning.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from enum import IntEnum
from typing import Protocol

import numpy as np


class SimulatorUnavailable(RuntimeError):
    """A backend that cannot start here (not installed, no build); the message says the fix."""


class Action(IntEnum):
    """The paper's action set; the integer value is the action's index everywhere."""

    MOVE_AHEAD = 0
    MOVE_BACK = 1
    ROTATE_LEFT = 2
    ROTATE_RIGHT = 3


ACTION_NAMES = ("MoveAhead", "MoveBack", "RotateLeft", "RotateRight")


@dataclass(frozen=True)
class Pose:
    """Agent pose on the floor plane: position in metres, heading in degrees (0 = +x, CCW)."""

    x: float
    y: float
    yaw: float

    def key(self) -> tuple[int, int, int]:
        """Hashable identity used to deduplicate tree states (0.1 mm, 0.01 degree resolution)."""
        return (round(self.x * 1e4), round(self.y * 1e4), round((self.yaw % 360.0) * 100) % 36000)

    def as_array(self) -> np.ndarray:
        return np.array([self.x, self.y, self.yaw], dtype=np.float64)


def apply_action(pose: Pose, action: Action, move_step: float, rotate_step_deg: float) -> Pose:
    """The pose an unobstructed action leads to (collisions are the backend's business)."""
    if action in (Action.MOVE_AHEAD, Action.MOVE_BACK):
        sign = 1.0 if action == Action.MOVE_AHEAD else -1.0
        rad = math.radians(pose.yaw)
        return Pose(
            pose.x + sign * move_step * math.cos(rad),
            pose.y + sign * move_step * math.sin(rad),
            pose.yaw,
        )
    turn = rotate_step_deg if action == Action.ROTATE_LEFT else -rotate_step_deg
    return Pose(pose.x, pose.y, (pose.yaw + turn) % 360.0)


@dataclass
class Observation:
    """One egocentric frame and its ground truth.

    ``boxes`` are ``[x0, y0, x1, y1]`` pixel edges (x1, y1 exclusive) around the *visible*
    pixels of each object; ``categories`` index the simulator's category list. ``depth`` is a
    depth sensor's frame where the backend renders one (the embedded one does; collection
    does not store it).
    """

    rgb: np.ndarray  # (H, W, 3) uint8
    boxes: np.ndarray  # (N, 4) float32
    categories: np.ndarray  # (N,) int64
    instance_ids: np.ndarray  # (N,) int64, stable within a scene
    areas: np.ndarray  # (N,) int64, visible pixel counts
    depth: np.ndarray | None = None  # (H, W) float32 camera depth (m, along the view axis)

    @property
    def num_objects(self) -> int:
        return len(self.categories)


class Simulator(Protocol):
    """What a backend offers. A simulator holds one scene at a time."""

    categories: list[str]

    def reset(self, scene_id: int, episode_seed: int) -> None:
        """Load scene ``scene_id`` (if not loaded) and re-randomise object placement."""

    def sample_pose(self, rng: np.random.Generator) -> Pose:
        """A random collision-free agent pose in the current scene."""

    def teleport(self, pose: Pose) -> bool:
        """Place the agent at ``pose``; False (agent unmoved) when the pose is not free."""

    def step(self, action: Action) -> bool:
        """Take ``action``; a blocked move leaves the agent in place and returns False."""

    def observe(self) -> Observation:
        """Render the current view with its ground-truth boxes."""

    @property
    def pose(self) -> Pose:
        """The agent's current pose."""

    def close(self) -> None:
        """Release the backend."""


def boxes_from_segmentation(
    seg: np.ndarray, instance_to_category: dict[int, int], min_area: int
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Boxes of the visible pixels of each instance in an (H, W) id mask.

    Ids not in ``instance_to_category`` (walls, floor, background) are ignored; instances with
    fewer than ``min_area`` pixels are dropped. Returns boxes, categories, instance ids, areas,
    ordered by instance id.
    """
    flat = seg.reshape(-1)
    ids, counts = np.unique(flat, return_counts=True)
    keep = [(int(i), int(c)) for i, c in zip(ids, counts, strict=True)
            if int(i) in instance_to_category and c >= min_area]
    width = seg.shape[1]
    boxes = np.zeros((len(keep), 4), np.float32)
    for row, (inst, _) in enumerate(keep):
        where = np.flatnonzero(flat == inst)
        ys, xs = np.divmod(where, width)
        boxes[row] = (xs.min(), ys.min(), xs.max() + 1, ys.max() + 1)
    cats = np.array([instance_to_category[i] for i, _ in keep], np.int64)
    inst_ids = np.array([i for i, _ in keep], np.int64)
    areas = np.array([c for _, c in keep], np.int64)
    return boxes, cats, inst_ids, areas
