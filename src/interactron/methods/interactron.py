"""Interactron (paper Algorithm 1): a learned loss adapts θ with one inner step at test time,
the supervisor φ is meta-trained through that step (second order), and a policy imitates the
trajectory with the lowest IFGA recorded so far over all explored trajectories.

Training does not follow the policy: every task visits its 4ⁿ trajectories in a per-task
random order, one per epoch, and a table keeps the latest cost of each (task, trajectory).
"""

from __future__ import annotations

import copy
import itertools
import math
from collections.abc import Callable, Iterator
from typing import Any

import numpy as np
import torch
import torch.nn.functional as F
from torch import Tensor, nn
from torch.func import grad, vmap

from interactron.config import Config
from interactron.data.features import FeatureCache, TaskFrames
from interactron.data.tree import follow
from interactron.methods.base import (
    Params,
    Reduction,
    SupervisorMethod,
    Total,
    alone,
    first_frame,
    flat,
    frame,
    task_slice,
)
from interactron.methods.view_teacher import view_loss
from interactron.models import attention
from interactron.models.detr.criterion import SetCriterion
from interactron.models.detr.detector import Detector

EXPLORE_STREAM = 11  # rng stream of the per-task exploration order


def top_scores(out: dict[str, Any]) -> Tensor:
    """The sum of every query's top class score (sigmoid, as the focal head scores) over the
    decoder layers of one frame's outputs (auxiliary layers included)."""
    return sum(o["logits"].sigmoid().amax(-1).sum() for o in [out, *out.get("aux", [])])


class Interactron(SupervisorMethod):
    """The learned loss adapts θ at test time; the learned policy picks the trajectory."""

    name = "interactron"
    learned_policy = True
    learns_loss = True

    @property
    def heads(self) -> tuple[str, ...]:  # type: ignore[override]
        """The learned loss's head (``supervisor.loss_form``) and, if learned, the policy's."""
        loss = "target" if self.cfg.supervisor.loss_form == "target" else "loss"
        return (loss, "policy") if self.learned_policy else (loss,)

    @property
    def adapts(self) -> bool:  # type: ignore[override]
        """False in the paper's "no train at test" ablation (``adapt.at_test``)."""
        return self.cfg.adapt.at_test

    @property
    def does(self) -> str:  # type: ignore[override]
        """What its detections are, for pictures."""
        return ("adapted by the learned loss" if self.adapts
                else "not adapted (no train at test)")

    def __init__(self, cfg: Config, detector: Detector, criterion: SetCriterion,
                 frames: int, train_tasks: int = 0) -> None:
        super().__init__(cfg, detector, criterion, frames, train_tasks)
        self.depth = frames - 1
        self.looks = self.learned_policy
        if cfg.adapt.learned_alpha:  # Meta-SGD: log step size of each θ tensor, part of φ
            self.alpha_of = {k: i for i, k in enumerate(sorted(self.theta()))}
            self.log_alpha = nn.Parameter(torch.full((len(self.alpha_of),),
                                                     math.log(cfg.adapt.alpha)))
        if self.learned_policy:  # latest trajectory cost per (task, trajectory); NaN = unseen
            self.register_buffer("cost_table", torch.full(
                (train_tasks, self.n_actions ** self.depth), float("nan"), dtype=torch.float64))

    # --- the learned loss and the inner step ---------------------------------------------
    def learned_loss(self, theta: Params, memory: Tensor, ref: Tensor | None,
                     poses: Tensor | None = None) -> Tensor:
        """L_ada^φ(θ, F) of one task: the supervisor over its frames and θ's detections."""
        out = self.decode_task(theta, memory, ref)
        return self.inner_loss(self.supervisor.pooled(memory)[None],
                               {k: out[k][None] for k in ("embed", "logits", "boxes")},
                               None if poses is None else poses[None])[0]

    def inner_loss(self, images: Tensor, out: dict[str, Tensor], poses: Tensor | None = None
                   ) -> Tensor:
        """The loss of the inner step per task (B,) from the tasks' pooled images, θ's
        detections (B, F, ...) and, where the supervisor reads them, the frames' poses: the
        learned loss, plus ``adapt.view_prior`` × the view teacher's hand-made loss where that
        is set (a named option; the paper has none)."""
        loss = self.supervisor.learned_loss(images, out["embed"], out["logits"], out["boxes"],
                                            poses)
        w = self.cfg.adapt.view_prior
        if w > 0:
            loss = loss + w * torch.stack([view_loss(x, self.cfg.adapt) for x in out["logits"]])
        return loss

    def inner_gradients(self, theta: Params, frames: TaskFrames, create_graph: bool,
                        per_task: bool = False) -> Params:
        """∇θ L_ada^φ(θ, Fᵢ) of every task (leading dim B); differentiable if ``create_graph``;
        ``per_task``: θ already has a leading B dim (a later step of the inner loop)."""
        if attention.fast_enabled():
            grads = self.batched_inner_gradients(theta, frames, create_graph, per_task)
        else:  # today's reference: per-task gradients by torch.func
            poses = self.poses(frames)
            dims = (0 if per_task else None, 0, None if frames.ref is None else 0,
                    None if poses is None else 0)
            grads = vmap(grad(self.learned_loss), in_dims=dims, randomness="different")(
                theta, frames.memory, frames.ref, poses)
        return grads if create_graph else {k: g.detach() for k, g in grads.items()}

    def batched_inner_gradients(self, theta: Params, frames: TaskFrames, create_graph: bool,
                                per_task: bool = False) -> Params:
        """The same gradients by plain autograd: θ expanded to one (stride-0) copy a task, the
        supervisor run once on the whole batch, and ∇ of Σᵢ L_ada(θ⁽ⁱ⁾, Fᵢ) taken w.r.t. the
        copies (task i's loss depends on its copy only). Plain autograd is what lets the
        supervisor use the fused, twice-differentiable attention (models/attention.py)."""
        b = frames.memory.shape[0]
        with torch.enable_grad():
            if not create_graph:  # a first-order step: a graph from fresh leaves only
                theta = {k: v.detach().requires_grad_() for k, v in theta.items()}
            copies = theta if per_task else {k: v.expand(b, *v.shape) for k, v in theta.items()}
            out = self.decode(copies, frames, per_task=True)
            loss = self.inner_loss(self.supervisor.pooled(frames.memory), out,
                                   self.poses(frames))
            grads = torch.autograd.grad(loss.sum(), list(copies.values()),
                                        create_graph=create_graph)
        return dict(zip(copies, grads, strict=True))

    def phi(self) -> list[nn.Parameter]:
        """φ: the supervisor's parameters, and the learned step sizes where there are some."""
        own = [self.log_alpha] if self.cfg.adapt.learned_alpha else []
        return [*self.supervisor.parameters(), *own]

    def inner_step(self, theta: Params, grads: Params) -> Params:
        """θᵢ = θ − α gᵢ (each element of α gᵢ clipped to ±inner_clip where that is set)."""
        a = self.cfg.adapt
        out = {}
        for k, g in grads.items():
            step = (self.log_alpha[self.alpha_of[k]].exp() if a.learned_alpha else a.alpha) * g
            if a.inner_clip > 0:
                step = step.clamp(-a.inner_clip, a.inner_clip)
            out[k] = theta[k] - step
        return out

    def adapt(self, theta: Params, frames: TaskFrames, create_graph: bool,
              first: Params | None = None) -> Params:
        """The inner step(s) of every task: θᵢ (leading dim B), differentiable if asked;
        ``first``: the first step's gradients, where they are already computed."""
        return self.adapt_steps(theta, frames, create_graph, first)[-1]

    def adapt_steps(self, theta: Params, frames: TaskFrames, create_graph: bool,
                    first: Params | None = None) -> list[Params]:
        """:meth:`adapt`'s θᵢ after each of its ``adapt.steps`` inner steps."""
        if first is None:
            first = self.inner_gradients(theta, frames, create_graph)
        steps = [self.inner_step(theta, first)]
        for _ in range(self.cfg.adapt.steps - 1):  # MAML's multi-step inner loop
            steps.append(self.inner_step(steps[-1], self.inner_gradients(
                steps[-1], frames, create_graph, True)))
        return steps

    def step_weights(self, step: int) -> list[float]:
        """The outer loss's weight of the θᵢ after each inner step at training step ``step``:
        the last one's alone (MAML), or under ``train.multi_step_loss`` = T (MAML++) equal
        weights annealed linearly until step T to the last one's alone."""
        k, t = self.cfg.adapt.steps, self.cfg.train.multi_step_loss
        r = max(0.0, 1 - step / t) if t else 0.0  # how much of the equal weights is left
        return [r / k] * (k - 1) + [1 - (k - 1) * r / k]

    def predict(self, frames: TaskFrames) -> dict[str, Any]:
        if not self.cfg.adapt.at_test:  # the paper's "no train at test" ablation
            return super().predict(frames)
        theta = {k: v.detach() for k, v in self.theta().items()}
        adapted = self.adapt(theta, frames, create_graph=False)
        return frame(self.decode(adapted, first_frame(frames), per_task=True), 0)

    # --- Algorithm 1 -----------------------------------------------------------------------
    def outer_losses(self, theta_i: Params, frames: TaskFrames, rng: np.random.Generator,
                     total: Total = alone.total) -> tuple[Tensor, Tensor]:
        """L_det(θᵢ, f₀), whose gradient updates θ (line 14), and L_det(θᵢ, Fᵢ), whose gradient
        through θᵢ updates φ (line 15), of the adapted detectors ``theta_i`` (leading dim B)."""
        t, targets = self.cfg.train, frames.targets
        out = self.decode(theta_i, frames, per_task=True)  # the adapted detector, every frame
        k = 0 if t.theta_frames == "first" else int(rng.integers(0, len(targets[0])))
        loss_theta = self.detection_loss(frame(out, k), [f[k] for f in targets], total)
        loss_phi = loss_theta if t.phi_frames == "first" else self.detection_loss(
            flat(out), [f for task in targets for f in task], total)
        return loss_theta, loss_phi

    def weighted_outer_losses(self, steps: list[Params], weights: list[float],
                              frames: TaskFrames, rng: np.random.Generator, total: Total
                              ) -> list[tuple[float, Params, Tensor, Tensor]]:
        """(weight, θᵢ, L_θ, L_φ) of :meth:`outer_losses` for the θᵢ after each inner step
        with a weight > 0, all on the same frames (every step but the last draws from a copy
        of ``rng``: the draws are the same, and ``rng`` advances as for one step)."""
        used = [(w, th) for w, th in zip(weights, steps, strict=True) if w > 0]
        return [(w, th, *self.outer_losses(th, frames, rng if j == len(used) - 1 else
                                           copy.deepcopy(rng), total))
                for j, (w, th) in enumerate(used)]

    def backward(self, frames: TaskFrames, rng: np.random.Generator,
                 reduction: Reduction = alone, step: int = 0) -> dict[str, float]:
        """One meta-step of Algorithm 1 on a batch whose trajectories Fᵢ were taken (lines
        3–11): fill the gradients of θ, φ and ρ (lines 12–16); returns numbers to log."""
        second_order, total = self.cfg.train.second_order, reduction.total
        # MAML++'s first-order warm-up (train.first_order_steps): θ's gradient of line 14
        # without the term through the inner step; φ's of line 15 stays second order
        theta_first = second_order and step < self.cfg.train.first_order_steps
        theta, phi = self.theta(), self.phi()
        # line 12: θᵢ ← θ − α ∇θ L_ada^φ(θ, Fᵢ), all tasks at once, graph kept (second order)
        g_ada = self.inner_gradients(theta, frames, create_graph=second_order)
        steps = self.adapt_steps(theta, frames, second_order, g_ada)  # adapt.steps > 1: more
        # line 14: θ ← θ − β₁ Σᵢ ∇θ L_det(θᵢ, f₀)   (authors' code: a random frame of Fᵢ)
        # line 15: φ ← φ − β₂ Σᵢ ∇φ L_det(θᵢ, Fᵢ)
        # (of the last θᵢ; MAML++'s multi-step loss: of the θᵢ after each inner step, weighted)
        outer = self.weighted_outer_losses(steps, self.step_weights(step), frames, rng, total)
        loss_theta = sum(w * lt for w, _, lt, _ in outer)
        loss_phi = sum(w * lp for w, _, _, lp in outer)
        logs: dict[str, float] = {}
        g_det = None  # ∇θ L_det(θ, f₀), computed once where the alignment term or IFGA needs it
        if self.cfg.train.align_loss > 0:  # a named option: φ also points g_ada at ∇θ L_det(f₀)
            part = self.cfg.train.align_target  # or at the gradient of one part of L_det(f₀)
            g_align = self.detection_gradients(frames, part.removesuffix("_unshifted"))
            g_det = g_align if part == "all" else None
            g_ada_seen = g_ada
            if part.endswith("_unshifted"):  # both without the shift of every score
                shift = self.score_shift_gradients(frames)
                g_ada_seen, g_align = (self.project_out(g, shift) for g in (g_ada, g_align))
            misalign = 1 - self.gradient_cosine(g_ada_seen, g_align)
            loss_phi = loss_phi + self.cfg.train.align_loss * misalign.sum() / total(
                float(len(misalign)))
            logs["align_cosine"] = 1 - total(misalign.sum().item()) / total(float(len(misalign)))
        # line 16: ρ ← ρ − β₃ Σᵢ ∇ρ L_pol(P_exp, P_int^ρ(Fᵢ)), P_exp from the cost table, into
        # which the costs of this batch's trajectories (every slice's) are recorded first
        # (train.trajectory_cost reach: the table holds every cost before training starts)
        loss_pol = None
        if self.learned_policy and self.cfg.train.trajectory_cost != "reach":
            costs, explored = self.walked_costs(frames, g_ada, g_det)
            self.record_costs(reduction.gather(self.cost_updates(frames, costs)))
            if explored is not None:
                self.record_costs(reduction.gather(self.cost_updates(frames.explored,
                                                                     explored)))
            logs["trajectory_cost"] = total(costs.sum().item()) / total(float(len(costs)))
        if self.learned_policy:
            loss_pol, pol_logs = self.policy_loss(frames, total)
            logs.update(pol_logs)
        # the gradients: θ's of line 14; φ's of line 15 (second order only: first order, θᵢ
        # does not depend on φ, so the learned loss gets none) and ρ's of line 16
        if theta_first:  # ∂L_det/∂θᵢ, summed over the tasks' own θᵢ (and the steps')
            per_step = [torch.autograd.grad(lt, list(th.values()), retain_graph=True)
                        for _, th, lt, _ in outer]
            g_theta = [sum(w * g.sum(0) for (w, *_), g in zip(outer, gs, strict=True))
                       for gs in zip(*per_step, strict=True)]
        else:
            g_theta = torch.autograd.grad(loss_theta, list(theta.values()), retain_graph=True)
        phi_objective = loss_phi if second_order else None
        if loss_pol is not None:
            phi_objective = loss_pol if phi_objective is None else phi_objective + loss_pol
        g_phi = (torch.autograd.grad(phi_objective, phi, allow_unused=True)
                 if phi_objective is not None else [None] * len(phi))
        for p, g in zip([*theta.values(), *phi], [*g_theta, *g_phi], strict=True):
            p.grad = None if g is None else g.detach()
        with torch.no_grad():  # for the log: what the inner step gained on frame 0
            before = self.detection_loss(frame(self.decode(self.theta(), first_frame(frames),
                                                           per_task=False), 0),
                                         [f[0] for f in frames.targets], total)
        # each slice's losses are its shares of the batch's: their totals are the batch's
        last_theta, last_phi = outer[-1][2:]  # the last inner step's, whatever the weights
        loss, loss_all, unadapted = (total(x.item()) for x in (last_theta, last_phi, before))
        return {"loss": loss, "loss_all_frames": loss_all, "loss_unadapted": unadapted,
                "inner_gain": unadapted - loss, **logs}

    # --- IFGA, the exploration table, P_exp and the policy loss ----------------------------
    def frame0_gradients(self, frames: TaskFrames, loss_of: Callable[[dict], Tensor]
                         ) -> Params:
        """∇θ of ``loss_of(frame 0's outputs)`` at θ copied per task (leading dim B), also
        under an evaluator's no_grad: what the two directions below share."""
        with torch.enable_grad():
            theta = {k: v.detach().expand(len(frames.memory), *v.shape).clone()
                     .requires_grad_() for k, v in self.theta().items()}
            out = frame(self.decode(theta, first_frame(frames), per_task=True), 0)
            grads = torch.autograd.grad(loss_of(out), list(theta.values()), allow_unused=True)
        return {k: torch.zeros_like(v) if g is None else g
                for (k, v), g in zip(theta.items(), grads, strict=True)}

    def detection_gradients(self, frames: TaskFrames, part: str = "all") -> Params:
        """∇θ L_det(θ, [f₀]) of every task (leading dim B), from frame 0's labels; ``part``
        (a key of :meth:`SetCriterion.weighted_terms`): of that part of L_det alone."""
        def loss(out: dict) -> Tensor:
            return sum(self.detection_loss(task_slice(out, i), [f[0]]) if part == "all" else
                       self.criterion.weighted_terms(task_slice(out, i), [f[0]])[part]
                       for i, f in enumerate(frames.targets))
        return self.frame0_gradients(frames, loss)

    def score_shift_gradients(self, frames: TaskFrames) -> Params:
        """∇θ of minus the sum of every frame-0 query's top class score (sigmoid, as the focal
        head scores) over the decoder layers, per task (leading dim B): a direction that reads
        no label, along which a step raises every score."""
        return self.frame0_gradients(frames, lambda out: -top_scores(out))

    @staticmethod
    def project_out(a: Params, d: Params) -> Params:
        """aᵢ without its component along dᵢ, per task (leading dim B); differentiable in a."""
        dot = sum((a[k] * d[k]).flatten(1).sum(1) for k in d)
        c = dot / sum(d[k].pow(2).flatten(1).sum(1) for k in d).clamp_min(1e-24)
        return {k: a[k] - c.view(-1, *[1] * (d[k].dim() - 1)) * d[k] for k in d}

    @staticmethod
    def gradient_cosine(a: Params, b: Params) -> Tensor:
        """cos(aᵢ, bᵢ) per task (B,) of two gradients over every θ tensor (leading dim B);
        differentiable in both."""
        dot = sum((a[k] * b[k]).flatten(1).sum(1) for k in b)
        na = sum(a[k].pow(2).flatten(1).sum(1) for k in b)
        nb = sum(b[k].pow(2).flatten(1).sum(1) for k in b)
        return dot / (na * nb).clamp_min(1e-24).sqrt()

    def ifga(self, frames: TaskFrames, g_ada: Params, g_det: Params | None = None) -> Tensor:
        """IFGA(Fᵢ) = Σ |∇θ L_ada^φ(θ, Fᵢ) − ∇θ L_det(θ, [f₀])| per task (B,); ``g_det``, if
        given, is the frame-0 gradient already computed (it depends on f₀ only)."""
        if g_det is None:
            g_det = self.detection_gradients(frames)
        return sum((g_ada[k].detach() - g_det[k]).abs().flatten(1).sum(1) for k in g_det)

    def every_trajectory(self, cache: FeatureCache, task: int, chunk: int = 64
                         ) -> Iterator[tuple[list[list[int]], TaskFrames, Params, Tensor]]:
        """Every one of ``task``'s 4ⁿ trajectories of the cached tree, ``chunk`` at a time in
        base-A order (:meth:`trajectory_index`): (actions, frames, ∇θ L_ada, IFGA) of each
        chunk, frame 0's gradient computed once (it is the same for all; needs the labels)."""
        theta = {k: v.detach() for k, v in self.theta().items()}
        every = [list(a) for a in itertools.product(range(self.n_actions), repeat=cache.depth)]
        tree = cache.tree(task)
        g_det = self.detection_gradients(cache.gather([task], [[0]]))
        for start in range(0, len(every), chunk):
            acts = every[start:start + chunk]
            frames = cache.gather([task] * len(acts), [follow(tree, a) for a in acts])
            g_ada = self.inner_gradients(theta, frames, create_graph=False)
            yield acts, frames, g_ada, self.ifga(frames, g_ada, g_det)

    def trajectory_costs(self, frames: TaskFrames, g_ada: Params, g_det: Params | None = None
                         ) -> Tensor:
        """Cost of each task's trajectory: IFGA (paper) or the adapted frame-0 loss (authors);
        ``reach`` costs come from the trees' labels before training (methods/reach.py)."""
        if self.cfg.train.trajectory_cost == "reach":
            raise ValueError("trajectory_cost reach is not computed from gradients: the table "
                             "is filled before training (interactron.methods.reach)")
        if self.cfg.train.trajectory_cost == "ifga":
            return self.ifga(frames, g_ada, g_det)
        with torch.no_grad():
            theta = {k: v.detach() for k, v in self.theta().items()}
            adapted = self.inner_step(theta, {k: g.detach() for k, g in g_ada.items()})
            out = frame(self.decode(adapted, first_frame(frames), per_task=True), 0)
            return torch.stack([self.detection_loss(task_slice(out, i), [f[0]])
                                for i, f in enumerate(frames.targets)])

    def trajectory_index(self, actions: list[int]) -> int:
        """Row of ``actions`` in the table: the actions read as base-A digits."""
        return int(np.ravel_multi_index(actions, (self.n_actions,) * self.depth))

    def expert_actions(self, task: int, actions: list[int]) -> list[int]:
        """P_exp along ``actions``: after each prefix, the action that starts the completion
        with the lowest recorded cost (-1 where no completion of the prefix was recorded; of
        tied actions, the first)."""
        return [int(p.argmax()) if p.sum() > 0 else -1
                for p in self.expert_distribution(task, actions)]

    def expert_distribution(self, task: int, actions: list[int]) -> Tensor:
        """P_exp along ``actions`` as a distribution (depth, A): after each prefix, uniform
        over the actions whose best recorded completion has the lowest cost (one action,
        unless costs tie exactly, as counts of ``trajectory_cost: reach`` do); a row of zeros
        where no completion of the prefix was recorded."""
        costs = self.cost_table[task].reshape((self.n_actions,) * self.depth)
        out = torch.zeros(self.depth, self.n_actions)
        for t in range(self.depth):
            sub = costs[tuple(actions[:t])].reshape(self.n_actions, -1)
            sub = torch.where(torch.isnan(sub), torch.inf, sub).min(1).values
            if torch.isfinite(sub).any():
                best = (sub == sub.min()).float()
                out[t] = best / best.sum()
        return out

    def policy_logits(self, frames: TaskFrames) -> Tensor:
        """P_int^ρ logits (B, F, A) after each given frame, from θ's (fixed) detections."""
        with torch.no_grad():
            out = self.decode(self.theta(), frames, per_task=False)
        return self.supervisor.policy(self.image_tokens(frames), out["embed"], out["logits"],
                                      out["boxes"], self.poses(frames))

    def cost_updates(self, frames: TaskFrames, costs: Tensor) -> list[tuple[int, int, float]]:
        """(task, trajectory row, cost) of each of the frames' trajectories."""
        if frames.tasks is None or frames.actions is None:
            raise ValueError("policy training needs the tasks and actions of the frames")
        return [(task, self.trajectory_index(actions), c) for task, actions, c in
                zip(frames.tasks, frames.actions, costs.tolist(), strict=True)]

    def walked_costs(self, frames: TaskFrames, g_ada: Params, g_det: Params | None = None
                     ) -> tuple[Tensor, Tensor | None]:
        """The cost of each task's trajectory (B,) and of each explored one (None where none
        were explored), from the inner gradients ``g_ada`` of the trajectories trained on;
        ``g_det``: frame 0's gradient where it is already computed."""
        if self.cfg.train.trajectory_cost != "ifga":
            g_det = None
        elif g_det is None:
            g_det = self.detection_gradients(frames)
        costs = self.trajectory_costs(frames, g_ada, g_det)
        x = frames.explored
        if x is None:
            return costs, None
        theta = {k: v.detach() for k, v in self.theta().items()}
        rows = [frames.tasks.index(k) for k in x.tasks]  # the same tasks: the same frame 0
        g_det_x = None if g_det is None else {k: v[rows] for k, v in g_det.items()}
        return costs, self.trajectory_costs(x, self.inner_gradients(theta, x, False), g_det_x)

    def record_costs(self, slices: list[list[tuple[int, int, float]]]) -> None:
        """Store the latest cost of each trajectory in the table (revisits overwrite), the
        updates of every slice of the batch in batch order: the table is then the same in
        every process, and the same as one process's with the whole batch."""
        for updates in slices:
            for task, row, c in updates:
                self.cost_table[task, row] = c

    def policy_loss(self, frames: TaskFrames, total: Total = alone.total
                    ) -> tuple[Tensor, dict[str, float]]:
        """L_pol = −P_expᵀ log P_int^ρ along every trajectory walked or explored (the frames
        before each action are the policy's input, P_exp comes from the cost table), and the
        numbers to log: the loss, how often the policy picks (one of) P_exp's actions, the
        coverage."""
        losses, agree = [], []
        for w in [frames] if frames.explored is None else [frames, frames.explored]:
            expert = torch.stack([self.expert_distribution(task, actions) for task, actions in
                                  zip(w.tasks, w.actions, strict=True)]).to(w.memory.device)
            logits = self.policy_logits(w.span(0, self.depth))  # where actions are chosen
            known = expert.sum(-1) > 0  # (B, depth): decisions with a recorded completion
            losses.append(-(expert * F.log_softmax(logits, -1)).sum(-1)[known].sum())
            agree.append(expert.gather(-1, logits.argmax(-1, keepdim=True))[..., 0][known] > 0)
        agreed = torch.cat(agree).float()
        count = total(float(len(agreed)))  # decisions with an expert action, over the batch
        loss = sum(losses) / count
        return loss, {"policy_loss": total(loss.item()),
                      "policy_agreement": total(agreed.sum().item()) / count,
                      "table_coverage": self.coverage()}

    def coverage(self) -> float:
        """Fraction of (task, trajectory) pairs with a recorded cost."""
        return float((~torch.isnan(self.cost_table)).float().mean()) if self.cost_table.numel() \
            else 0.0

    # --- the policy --------------------------------------------------------------------
    def next_action(self, frames: TaskFrames | None, rng: np.random.Generator) -> int:
        if not self.learned_policy:
            return super().next_action(frames, rng)
        frames = frames.to(self.device)
        if attention.fast_enabled() and not self.training and frames.memory.shape[0] == 1:
            return int(self.episode_policy_logits(frames).argmax())
        return int(self.policy_logits(frames)[0, -1].argmax())

    @torch.no_grad()
    def episode_policy_logits(self, frames: TaskFrames) -> Tensor:
        """``policy_logits(frames)[0, -1]`` of one episode seen one frame more than at the
        last call: the earlier frames' decoder outputs and supervisor keys / values are kept
        (the policy is block-causal, they do not change), so only the new frame is decoded and
        run. Recomputed from frame 0 whenever the earlier frames or any weight changed."""
        n, ref = frames.memory.shape[1], frames.ref
        weights = [*self.theta().values(), *self.supervisor.parameters()]
        key = [(w.data_ptr(), w._version) for w in weights]
        poses = self.poses(frames)  # of every frame: odometry runs from frame 0
        c, start, past = getattr(self, "_episode", None), 0, None
        if (c is not None and c["key"] == key and c["frames"] == n - 1
                and torch.equal(c["memory"], frames.memory[:, :n - 1])
                and (ref is None or torch.equal(c["ref"], ref[:, :n - 1]))
                and (poses is None or torch.equal(c["poses"], poses[:, :n - 1]))):
            start, past = n - 1, c["past"]
        for f in range(start, n):
            one = frames.span(f, f + 1)
            out = self.decode(None, one, per_task=False)  # θ is the detector's own here
            logits, past = self.supervisor.policy_step(
                past, f, self.image_tokens(one), out["embed"], out["logits"], out["boxes"],
                None if poses is None else poses[:, f:f + 1])
        self._episode = {"key": key, "frames": n, "memory": frames.memory.clone(),
                         "ref": None if ref is None else ref.clone(), "poses": poses,
                         "past": past}
        return logits[0]

    def training_actions(self, task: int, epoch: int, depth: int, rng: np.random.Generator
                         ) -> list[list[int]] | None:
        """Exhaustive exploration: a per-task random order of all 4ⁿ trajectories, walked
        ``explore_per_step`` at a time (the first is trained on, the others only scored), so
        after 4ⁿ / explore_per_step epochs every trajectory of every task has been visited."""
        if not self.learned_policy:
            return None
        n, k = self.n_actions ** depth, self.cfg.train.explore_per_step
        order = np.random.default_rng([self.cfg.seed, EXPLORE_STREAM, task]).permutation(n)
        return [[int(a) for a in np.unravel_index(order[(epoch * k + j) % n],
                                                  (self.n_actions,) * depth)]
                for j in range(min(k, n))]
