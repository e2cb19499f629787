"""Interactron-Rand: Interactron with the random policy P_rand instead of a learned one (no
policy tokens, no trajectory table); the same learned loss and meta-training."""

from __future__ import annotations

import torch
from torch import Tensor

from interactron.frames import TaskFrames
from interactron.methods.base import Params, Reduction
from interactron.methods.interactron import Interactron


class InteractronRand(Interactron):
    """Interactron's learned loss with the random policy P_rand."""

    name = "interactron-rand"
    learned_policy = False

    def imitation(self, frames: TaskFrames, g_ada: Params, reduction: Reduction
                  ) -> tuple[Tensor, dict[str, float]]:
        """No policy to train (line 16 is skipped): a zero loss, nothing to log."""
        return torch.zeros((), device=frames.memory.device), {}
