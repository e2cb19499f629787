"""The in-domain control: θ trained on the training tasks with the plain detection loss, no
supervisor and no adaptation, at the methods' own budget (the epochs, steps and θ's learning
rate of Interactron-Rand). Under a pretraining in which the task domain is a minority (the
paper's protocol, configs/mixed.yaml) it separates what training on the task data is worth
from what adapting at test time adds to it."""

from __future__ import annotations

import numpy as np

from interactron.frames import TaskFrames
from interactron.methods.base import Method, Reduction, alone, first_frame, flat


class InDomain(Method):
    """The detector with θ trained on the training tasks' frames: frame 0 only, or every
    frame of the random trajectory each task walks (``train.in_domain_frames``)."""

    name = "in-domain"
    does = "the detector trained on the task data, not adapted"

    @property
    def moves(self) -> bool:  # type: ignore[override]
        """It walks P_rand's trajectories in training (the frames Interactron-Rand trains on);
        at test it detects on frame 0 alone."""
        return self.training and self.cfg.train.in_domain_frames == "trajectory"

    def next_action(self, frames: TaskFrames | None, rng: np.random.Generator) -> int:
        return int(rng.integers(0, self.n_actions))

    def backward(self, frames: TaskFrames, rng: np.random.Generator,
                 reduction: Reduction = alone, step: int = 0) -> dict[str, float]:
        """L_det of θ's detections on the batch's frames (their own labels); fills θ's
        gradients."""
        if self.cfg.train.in_domain_frames == "first":
            frames = first_frame(frames)
        out = flat(self.decode(self.theta(), frames, per_task=False))
        loss = self.detection_loss(out, [f for task in frames.targets for f in task],
                                   reduction.total)
        loss.backward()
        return {"loss": reduction.total(loss.item())}
