"""The trajectory-cost hook (Algorithm 1, line 16): what the learned policy imitates.

A cost is a function of tensors: each hook says which it reads (the flags of
:class:`TrajectoryCost`), Interactron computes them for the trajectories of each training step
(walked and explored) and records the hook's costs in its table (``cost_table``); P_exp is the
lowest-cost completion recorded there. IFGA is the paper's cost; the authors' code uses the
adapted detector's frame-0 loss; ``reach`` (a measured improvement,
:mod:`interactron.options.reach`) knows every cost from the trees' labels, fills the table in
its :meth:`~Reach.prepare`, and nothing is recorded during training.
"""

from __future__ import annotations

import torch
from torch import Tensor

from interactron.options.hook import Hook, TrainingSetup
from interactron.options.reach import reach_costs

Params = dict[str, Tensor]


class TrajectoryCost(Hook):
    """The cost of each task's trajectory (B,) from the tensors its flags ask for."""

    uses_frame0_gradient = False  # :meth:`costs` reads g_det = ∇θ L_det(θ, f₀)
    needs_adapted_loss = False  # :meth:`costs` reads L_det(θᵢ, f₀) after the inner step
    known_before_training = False  # :meth:`prepare` fills the table; none recorded in training

    def costs(self, g_ada: Params, g_det: Params | None, adapted_loss: Tensor | None
              ) -> Tensor:
        """Each task's cost (B,) from its inner gradients ``g_ada`` (B, ...), and frame 0's
        ``g_det`` or the adapted frame-0 losses ``adapted_loss`` (B,) where the flags ask."""
        raise NotImplementedError


def ifga_costs(g_ada: Params, g_det: Params) -> Tensor:
    """Σ |∇θ L_ada^φ(θ, Fᵢ) − ∇θ L_det(θ, f₀)| per task (B,), of gradients with leading dim B."""
    return sum((g_ada[k].detach() - g_det[k]).abs().flatten(1).sum(1) for k in g_det)


class IFGA(TrajectoryCost):
    """IFGA(Fᵢ) = Σ |∇θ L_ada^φ(θ, Fᵢ) − ∇θ L_det(θ, f₀)| (the paper)."""

    uses_frame0_gradient = True

    def costs(self, g_ada: Params, g_det: Params | None, adapted_loss: Tensor | None
              ) -> Tensor:
        if g_det is None:
            raise ValueError("IFGA reads frame 0's gradient (uses_frame0_gradient)")
        return ifga_costs(g_ada, g_det)


class AdaptedLoss(TrajectoryCost):
    """``options.trajectory_cost: adapted_loss``: the frame-0 detection loss after the inner
    step on the trajectory (the authors' code)."""

    needs_adapted_loss = True

    def costs(self, g_ada: Params, g_det: Params | None, adapted_loss: Tensor | None
              ) -> Tensor:
        if adapted_loss is None:
            raise ValueError("the adapted loss cost reads L_det(θᵢ, f₀) (needs_adapted_loss)")
        return adapted_loss


class Reach(TrajectoryCost):
    """``options.trajectory_cost: reach``: minus the detector's frame-0 misses a trajectory
    reaches (:func:`interactron.options.reach.reach_costs`), filled before training."""

    known_before_training = True

    def prepare(self, setup: TrainingSetup) -> None:
        """The learned policy's every trajectory cost from the trees' labels, store after
        store, so P_exp is exact from the first step (nothing without a learned policy)."""
        if setup.cost_table is None:
            return
        with torch.no_grad():
            setup.cost_table.copy_(torch.cat([
                reach_costs(s, "train", c, setup.detector, setup.progress)
                for s, c in zip(setup.stores, setup.caches, strict=True)]))


COSTS: dict[str, type[TrajectoryCost]] = {"ifga": IFGA, "adapted_loss": AdaptedLoss,
                                          "reach": Reach}
