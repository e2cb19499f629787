"""Multi-frame baseline: the supervisor as a fusion layer over all frames, trained directly on
frame 0's labels. Its class and box heads correct frame 0's detections (residuals in logit
space, zero at initialisation, so training starts from the single-frame detector)."""

from __future__ import annotations

from typing import Any

import numpy as np

from interactron.frames import TaskFrames
from interactron.methods.base import Params, Reduction, SupervisorMethod, alone, frame
from interactron.models.detr.box_ops import inverse_sigmoid


class MultiFrame(SupervisorMethod):
    """The supervisor fuses every frame's detections into corrections of frame 0's."""

    name = "multi-frame"
    does = "frame 0 fused with the episode's frames"
    heads = ("fuse",)

    def predict(self, frames: TaskFrames) -> dict[str, Any]:
        return self.predict_with(self.theta(), frames, per_task=False)

    def predict_with(self, theta: Params, frames: TaskFrames, per_task: bool) -> dict[str, Any]:
        """Fused frame-0 outputs with decoder parameters ``theta`` (per task: leading B dim)."""
        out = self.decode(theta, frames, per_task=per_task)
        images = self.image_tokens(frames)
        d_logits, d_boxes = self.supervisor.fuse(images, out["embed"], out["logits"],
                                                 out["boxes"])
        f0 = frame(out, 0)
        return {"logits": f0["logits"] + d_logits, "embed": f0["embed"],
                "boxes": (inverse_sigmoid(f0["boxes"]) + d_boxes).sigmoid()}

    def backward(self, frames: TaskFrames, rng: np.random.Generator,
                 reduction: Reduction = alone, step: int = 0) -> dict[str, float]:
        """L_det of the fused frame-0 detections; fills the gradients of θ and φ."""
        loss = self.detection_loss(self.predict(frames), [t[0] for t in frames.targets],
                                   reduction.total)
        loss.backward()
        return {"loss": reduction.total(loss.item())}
