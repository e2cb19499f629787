"""View teacher: a hand-made test-time loss that learns by moving (a peer the paper lacks).

The frozen detector's confident detections in the *other* views of a random trajectory vouch
for the classes present around the agent. Each such class is mapped back to frame 0 by
matching: the frame-0 query that scores it highest, if it scores it at least
``view_teacher.floor``, becomes a pseudo-label of that class (its own box), next to frame 0's own
confident detections. One SGD step of θ on the confidence-weighted class loss of these
labels (every other query pushed towards background), then frame 0 is detected again.
The loss is :func:`interactron.models.view_loss.view_loss`, which ``options.view_prior``
also adds to Interactron's inner step.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from torch import Tensor

from interactron.frames import TaskFrames
from interactron.methods.base import Method, Params, first_frame, frame, loss_step
from interactron.models.view_loss import view_loss


class ViewTeacher(Method):
    name = "view-teacher"
    moves = True  # P_rand, the trajectories Interactron-Rand sees

    def next_action(self, frames: TaskFrames | None, rng: np.random.Generator) -> int:
        return int(rng.integers(0, self.n_actions))

    def view_loss(self, theta: Params, memory: Tensor, ref: Tensor | None) -> Tensor:
        t = self.cfg.view_teacher
        return view_loss(self.decode_task(theta, memory, ref)["logits"], t.threshold,
                         t.floor, t.background)

    def predict(self, frames: TaskFrames) -> dict[str, Any]:
        adapted = loss_step(self.view_loss, self.theta(), frames, self.cfg.view_teacher.lr)
        return frame(self.decode(adapted, first_frame(frames), per_task=True), 0)
