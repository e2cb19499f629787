"""The trajectory-cost hook (Algorithm 1, line 16): what the learned policy imitates.

Each training step records the cost of every trajectory it walked or explored in the method's
table (``cost_table``), and P_exp is the lowest-cost completion recorded there. IFGA is the
paper's cost; the authors' code uses the adapted detector's frame-0 loss; ``reach`` (a measured
improvement, :mod:`interactron.options.reach`) knows every cost from the trees' labels before
training, so nothing is recorded during it.
"""

from __future__ import annotations

from typing import Any

import torch
from torch import Tensor

from interactron.frames import TaskFrames

Params = dict[str, Tensor]


class TrajectoryCost:
    """Costs computed from each step's gradients; subclasses say which (:meth:`costs`)."""

    uses_frame0_gradient = False  # whether :meth:`costs` reads ∇θ L_det(θ, f₀)
    known_before_training = False  # the table is filled once, before the first step

    def costs(self, method: Any, frames: TaskFrames, g_ada: Params, g_det: Params | None
              ) -> Tensor:
        """The cost of each task's trajectory (B,) from its inner gradients ``g_ada``."""
        raise NotImplementedError

    def record(self, method: Any, frames: TaskFrames, g_ada: Params, reduction: Any
               ) -> dict[str, float]:
        """Record the costs of the batch's trajectories (every slice's, in batch order) and of
        the explored ones; returns the mean cost of the walked ones, to log."""
        g_det = method.detection_gradients(frames) if self.uses_frame0_gradient else None
        costs = self.costs(method, frames, g_ada, g_det)
        method.record_costs(reduction.gather(method.cost_updates(frames, costs)))
        x = frames.explored
        if x is not None:  # the same tasks: the same frame 0, so the same frame-0 gradient
            rows = [frames.tasks.index(k) for k in x.tasks]
            g_x = None if g_det is None else {k: v[rows] for k, v in g_det.items()}
            theta = {k: v.detach() for k, v in method.theta().items()}
            explored = self.costs(method, x, method.inner_gradients(theta, x, False), g_x)
            method.record_costs(reduction.gather(method.cost_updates(x, explored)))
        total = reduction.total
        return {"trajectory_cost": total(costs.sum().item()) / total(float(len(costs)))}


class IFGA(TrajectoryCost):
    """IFGA(Fᵢ) = Σ |∇θ L_ada^φ(θ, Fᵢ) − ∇θ L_det(θ, f₀)| (the paper)."""

    uses_frame0_gradient = True

    def costs(self, method: Any, frames: TaskFrames, g_ada: Params, g_det: Params | None
              ) -> Tensor:
        return method.ifga(frames, g_ada, g_det)


class AdaptedLoss(TrajectoryCost):
    """``options.trajectory_cost: adapted_loss``: the frame-0 detection loss after the inner
    step on the trajectory (the authors' code)."""

    def costs(self, method: Any, frames: TaskFrames, g_ada: Params, g_det: Params | None
              ) -> Tensor:
        with torch.no_grad():
            theta = {k: v.detach() for k, v in method.theta().items()}
            return method.frame0_losses(method.adapt(theta, frames, False, g_ada), frames)


class Reach(TrajectoryCost):
    """``options.trajectory_cost: reach``: minus the detector's frame-0 misses a trajectory
    reaches (:func:`interactron.options.reach.reach_costs`), filled before training."""

    known_before_training = True

    def record(self, method: Any, frames: TaskFrames, g_ada: Params, reduction: Any
               ) -> dict[str, float]:
        return {}


COSTS: dict[str, type[TrajectoryCost]] = {"ifga": IFGA, "adapted_loss": AdaptedLoss,
                                          "reach": Reach}
