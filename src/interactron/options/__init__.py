"""Named departures from the paper's Algorithm 1, each a small object overriding one hook.

:class:`~interactron.methods.interactron.Interactron` calls seven hooks, one for each place
where the authors' code or a measured improvement differs from the paper:

=================  ==========================  =============================================
hook               paper                       options (``options:`` section of the config)
=================  ==========================  =============================================
``inner_loss``     the learned loss L_ada^φ    ``view_prior``: + w × the view teacher's loss
``step``           θᵢ = θ − α g                ``inner_clip``: each element of α g clipped
``theta_frame``    θ's outer loss on f₀        ``theta_frame: random``: a random frame
``theta_grad``     second order, through θᵢ    ``theta_first_order``: ∂L/∂θᵢ only
``trajectory``     IFGA                        ``trajectory_cost``: adapted_loss, reach
``outer``          Σᵢ of each task's L_det     ``outer_loss: batch_mean``: the batch's box mean
``supervisor``     φ on L_det, ρ on L_pol      ``policy_trains_trunk``: L_det + L_pol on all
=================  ==========================  =============================================

The last two are the only ones whose config default is not the paper's form: the CPU and
local presets' runs were trained with ``batch_mean`` and ``policy_trains_trunk``; the paper
preset sets the paper's.

:func:`hooks` builds them from a config, in this one place. Each hook may do something
before training starts (:meth:`~interactron.options.hook.Hook.prepare`: ``reach`` fills the
policy's cost table there); the training set-up calls it for every hook.
"""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass, fields

from interactron.config import Config
from interactron.options.hook import Hook
from interactron.options.inner import ElementClip, LearnedLoss, Step, ViewPrior
from interactron.options.outer import (
    BatchMean,
    FirstFrame,
    FirstOrderTheta,
    RandomFrame,
    SecondOrderTheta,
    SharedTrunk,
    SplitSupervisor,
    TaskSum,
)
from interactron.options.trajectory import COSTS, TrajectoryCost


@dataclass(frozen=True)
class Hooks:
    """The seven hooks of Algorithm 1 that options override."""

    inner_loss: LearnedLoss
    step: Step
    theta_frame: FirstFrame
    theta_grad: SecondOrderTheta
    trajectory: TrajectoryCost
    outer: BatchMean
    supervisor: SplitSupervisor

    def __iter__(self) -> Iterator[Hook]:
        """The seven hooks, in the order above."""
        return (getattr(self, f.name) for f in fields(self))


def hooks(cfg: Config) -> Hooks:
    """The hooks ``cfg.options`` asks for (the paper's where an option is at its default)."""
    o, v = cfg.options, cfg.view_teacher
    return Hooks(
        inner_loss=(ViewPrior(o.view_prior, v.threshold, v.floor, v.background)
                    if o.view_prior > 0 else LearnedLoss()),
        step=ElementClip(o.inner_clip) if o.inner_clip > 0 else Step(),
        theta_frame=RandomFrame() if o.theta_frame == "random" else FirstFrame(),
        theta_grad=FirstOrderTheta() if o.theta_first_order else SecondOrderTheta(),
        trajectory=COSTS[o.trajectory_cost](),
        outer=TaskSum() if o.outer_loss == "task_sum" else BatchMean(),
        supervisor=SharedTrunk() if o.policy_trains_trunk else SplitSupervisor(),
    )
