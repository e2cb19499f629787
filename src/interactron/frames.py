"""The frames a method is given: B tasks × F frames of the frozen encoder's output.

They come from the feature cache (training, stored tasks) or from the live agent's encoder
(``Method.encode_frames``); a method knows this shape and nothing of where it came from.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import Tensor


@dataclass
class TaskFrames:
    """Frames of B tasks: memory (B, F, L, d), refs (B, F, Q, 4) or None, targets (B lists of
    F dicts with ``labels`` and normalised cxcywh ``boxes``; empty at test time), and, in
    training, the task indices and the actions that led to the frames."""

    memory: Tensor
    ref: Tensor | None
    targets: list[list[dict[str, Tensor]]]
    tasks: list[int] | None = None
    actions: list[list[int]] | None = None
    explored: TaskFrames | None = None  # more trajectories of the same tasks, only scored

    def span(self, start: int, stop: int) -> TaskFrames:
        """Frames ``start``..``stop - 1`` of every task: memory, refs and targets."""
        return TaskFrames(self.memory[:, start:stop],
                          None if self.ref is None else self.ref[:, start:stop],
                          [t[start:stop] for t in self.targets])

    def to(self, device: torch.device | str) -> TaskFrames:
        """The same frames (and targets, and explored frames) on ``device``."""
        move = lambda t: {k: v.to(device) for k, v in t.items()}  # noqa: E731
        return TaskFrames(self.memory.to(device), None if self.ref is None else
                          self.ref.to(device), [[move(t) for t in task] for task in self.targets],
                          self.tasks, self.actions,
                          None if self.explored is None else self.explored.to(device))
