"""TENT on the detector: a hand-designed test-time loss (not in the paper) as a peer of the
learned one. One SGD step per task lowers the entropy of every query's class distribution over
all frames of a random trajectory, moving only the decoder's LayerNorm affine parameters; then
frame 0 is detected with the adapted decoder."""

from __future__ import annotations

from typing import Any

import numpy as np
from torch import Tensor

from interactron.frames import TaskFrames
from interactron.methods.base import Method, Params, first_frame, frame, loss_step


def query_entropy(logits: Tensor) -> Tensor:
    """Mean entropy of the softmax class distribution of every query (any leading dims)."""
    logp = logits.log_softmax(-1)
    return -(logp.exp() * logp).sum(-1).mean()


class Tent(Method):
    """One entropy step on the decoder's LayerNorms over a random trajectory's frames."""

    name = "tent"
    does = "adapted by TENT (one entropy step)"
    adapts = True
    moves = True  # P_rand: the same uniform trajectories Interactron-Rand sees

    def next_action(self, frames: TaskFrames | None, rng: np.random.Generator) -> int:
        return int(rng.integers(0, self.n_actions))

    def norms(self) -> Params:
        """The decoder's LayerNorm weights and biases: the only parameters TENT moves."""
        return {k: v.detach() for k, v in self.detector.adapted_parameters().items()
                if k.startswith("decoder.") and ".norm" in k}

    def entropy(self, norms: Params, memory: Tensor, ref: Tensor | None) -> Tensor:
        return query_entropy(self.decode_task(norms, memory, ref)["logits"])

    def predict(self, frames: TaskFrames) -> dict[str, Any]:
        adapted = loss_step(self.entropy, self.norms(), frames, self.cfg.tent.lr)
        return frame(self.decode(adapted, first_frame(frames), per_task=True), 0)
