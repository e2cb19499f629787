"""Interactron (paper Algorithm 1): a learned loss adapts θ with one inner step at test time,
the supervisor φ is meta-trained through that step (second order), and a policy imitates the
trajectory with the lowest IFGA recorded so far over all explored trajectories.

Training does not follow the policy: every task visits its 4ⁿ trajectories in a per-task
random order, one per epoch, and a table keeps the latest cost of each (task, trajectory).
Where the authors' code or a measured improvement departs from the paper, a hook of
:mod:`interactron.options` says how (``self.hooks``); the steps below are the paper's.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import torch
import torch.nn.functional as F
from torch import Tensor

from interactron.config import Config
from interactron.frames import TaskFrames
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
from interactron.methods.policy import PolicyTable
from interactron.models.detr.criterion import SetCriterion
from interactron.models.detr.detector import Detector
from interactron.options import hooks
from interactron.options.trajectory import ifga_costs


class Interactron(PolicyTable, SupervisorMethod):
    """The learned loss adapts θ at test time; the learned policy picks the trajectory."""

    name = "interactron"
    learned_policy = True
    learns_loss = True

    @property
    def heads(self) -> tuple[str, ...]:  # type: ignore[override]
        """The learned loss's head and, if learned, the policy's."""
        return ("loss", "policy") if self.learned_policy else ("loss",)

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
        self.hooks = hooks(cfg)
        if self.learned_policy:
            self.init_table(train_tasks)

    # --- the inner step (line 12) ---------------------------------------------------------
    def inner_gradients(self, theta: Params, frames: TaskFrames, create_graph: bool) -> Params:
        """∇θ L_ada^φ(θ, Fᵢ) of every task (leading dim B), differentiable if ``create_graph``:
        θ expanded to one (stride-0) copy a task, the supervisor run once on the whole batch,
        and ∇ of Σᵢ L_ada(θ⁽ⁱ⁾, Fᵢ) taken w.r.t. the copies (task i's loss depends on its copy
        only). Plain autograd lets the supervisor use the fused, twice-differentiable
        attention (models/attention.py)."""
        b = frames.memory.shape[0]
        with torch.enable_grad():
            if not create_graph:  # a first-order step: a graph from fresh leaves only
                theta = {k: v.detach().requires_grad_() for k, v in theta.items()}
            copies = {k: v.expand(b, *v.shape) for k, v in theta.items()}
            out = self.decode(copies, frames, per_task=True)
            loss = self.hooks.inner_loss(self.supervisor, self.image_tokens(frames), out)
            grads = torch.autograd.grad(loss.sum(), list(copies.values()),
                                        create_graph=create_graph)
        return {k: g if create_graph else g.detach() for k, g in zip(copies, grads, strict=True)}

    def adapt(self, theta: Params, frames: TaskFrames, create_graph: bool,
              grads: Params | None = None) -> Params:
        """θᵢ = θ − α ∇θ L_ada^φ(θ, Fᵢ) of every task (leading dim B), differentiable if
        asked; ``grads``: the inner gradients, where they are already computed."""
        if grads is None:
            grads = self.inner_gradients(theta, frames, create_graph)
        return self.hooks.step(theta, grads, self.cfg.adapt.alpha)

    def predict(self, frames: TaskFrames) -> dict[str, Any]:
        if not self.cfg.adapt.at_test:  # the paper's "no train at test" ablation
            return super().predict(frames)
        theta = {k: v.detach() for k, v in self.theta().items()}
        adapted = self.adapt(theta, frames, create_graph=False)
        return frame(self.decode(adapted, first_frame(frames), per_task=True), 0)

    # --- Algorithm 1, lines 12-16 ---------------------------------------------------------
    def backward(self, frames: TaskFrames, rng: np.random.Generator,
                 reduction: Reduction = alone, step: int = 0) -> dict[str, float]:
        """One meta-step of Algorithm 1 on a batch whose trajectories Fᵢ were taken (lines
        3–11): fill the gradients of θ, φ and ρ (lines 12–16); returns numbers to log."""
        total, targets = reduction.total, frames.targets
        theta, phi = self.theta(), list(self.supervisor.named_parameters())
        # line 12: θᵢ ← θ − α ∇θ L_ada^φ(θ, Fᵢ), all tasks at once, graph kept (second order)
        g_ada = self.inner_gradients(theta, frames, create_graph=True)
        theta_i = self.adapt(theta, frames, True, g_ada)
        out = self.decode(theta_i, frames, per_task=True)  # the adapted detectors, every frame
        # line 14: θ ← θ − β₁ Σᵢ ∇θ L_det(θᵢ, f₀)
        k = self.hooks.theta_frame(rng, len(targets[0]))
        loss_theta = self.hooks.outer(self.detection_loss, frame(out, k),
                                      [f[k] for f in targets], 1, total)
        # line 15: φ ← φ − β₂ Σᵢ ∇φ L_det(θᵢ, Fᵢ)
        loss_phi = self.hooks.outer(self.detection_loss, flat(out),
                                    [f for task in targets for f in task], len(targets[0]), total)
        # line 16: ρ ← ρ − β₃ Σᵢ ∇ρ L_pol(P_exp, P_int^ρ(Fᵢ)), this batch's costs recorded first
        loss_pol, logs = self.imitation(frames, g_ada, reduction)
        g_theta = self.hooks.theta_grad(loss_theta, theta, theta_i)
        g_phi = self.hooks.supervisor(loss_phi, loss_pol, phi)
        for p, g in zip([*theta.values(), *(p for _, p in phi)], [*g_theta, *g_phi], strict=True):
            p.grad = None if g is None else g.detach()
        with torch.no_grad():  # for the log: what the inner step gained on frame 0
            before = self.hooks.outer(self.detection_loss, frame(self.decode(
                theta, first_frame(frames), per_task=False), 0), [f[0] for f in targets], 1,
                total)
        # each slice's losses are its shares of the batch's: their totals are the batch's
        loss, loss_all, unadapted = (total(x.item()) for x in (loss_theta, loss_phi, before))
        return {"loss": loss, "loss_all_frames": loss_all, "loss_unadapted": unadapted,
                "inner_gain": unadapted - loss, **logs}

    def imitation(self, frames: TaskFrames, g_ada: Params, reduction: Reduction
                  ) -> tuple[Tensor, dict[str, float]]:
        """Line 16's loss L_pol, after the costs of the batch's trajectories are recorded in
        the table, and the numbers to log."""
        logs = self.record_trajectories(frames, g_ada, reduction)
        loss, policy_logs = self.policy_loss(frames, reduction.total)
        return loss, {**logs, **policy_logs}

    # --- the trajectory costs P_exp imitates ----------------------------------------------
    def record_trajectories(self, frames: TaskFrames, g_ada: Params, reduction: Reduction
                            ) -> dict[str, float]:
        """Record the costs of the batch's trajectories (every slice's, in batch order) and of
        the explored ones in the table; returns the mean cost of the walked ones, to log.
        Nothing where the cost is known before training (the hook's ``prepare`` filled it)."""
        cost = self.hooks.trajectory
        if cost.known_before_training:
            return {}
        g_det = self.detection_gradients(frames) if cost.uses_frame0_gradient else None
        costs = self.trajectory_costs(frames, g_ada, g_det)
        self.record_costs(reduction.gather(self.cost_updates(frames, costs)))
        x = frames.explored
        if x is not None:  # the same tasks: the same frame 0, so the same frame-0 gradient
            rows = [frames.tasks.index(k) for k in x.tasks]
            g_x = None if g_det is None else {k: v[rows] for k, v in g_det.items()}
            theta = {k: v.detach() for k, v in self.theta().items()}
            explored = self.trajectory_costs(x, self.inner_gradients(theta, x, False), g_x)
            self.record_costs(reduction.gather(self.cost_updates(x, explored)))
        total = reduction.total
        return {"trajectory_cost": total(costs.sum().item()) / total(float(len(costs)))}

    def trajectory_costs(self, frames: TaskFrames, g_ada: Params, g_det: Params | None
                         ) -> Tensor:
        """The trajectory-cost hook's cost of each task (B,) (:mod:`interactron.options.
        trajectory`), of what it reads: the inner gradients ``g_ada``, frame 0's ``g_det``
        and, where it asks, the frame-0 losses after the inner step."""
        cost, adapted = self.hooks.trajectory, None
        if cost.needs_adapted_loss:
            with torch.no_grad():
                theta = {k: v.detach() for k, v in self.theta().items()}
                adapted = self.frame0_losses(self.adapt(theta, frames, False, g_ada), frames)
        return cost.costs(g_ada, g_det, adapted)

    # --- IFGA and the policy loss ---------------------------------------------------------
    def detection_gradients(self, frames: TaskFrames) -> Params:
        """∇θ L_det(θ, [f₀]) of every task (leading dim B), from frame 0's labels, at θ copied
        per task (also under an evaluator's no_grad)."""
        with torch.enable_grad():
            theta = {k: v.detach().expand(len(frames.memory), *v.shape).clone()
                     .requires_grad_() for k, v in self.theta().items()}
            out = frame(self.decode(theta, first_frame(frames), per_task=True), 0)
            loss = sum(self.detection_loss(task_slice(out, i), [f[0]])
                       for i, f in enumerate(frames.targets))
            grads = torch.autograd.grad(loss, list(theta.values()), allow_unused=True)
        return {k: torch.zeros_like(v) if g is None else g
                for (k, v), g in zip(theta.items(), grads, strict=True)}

    def ifga(self, frames: TaskFrames, g_ada: Params, g_det: Params | None = None) -> Tensor:
        """IFGA(Fᵢ) = Σ |∇θ L_ada^φ(θ, Fᵢ) − ∇θ L_det(θ, [f₀])| per task (B,); ``g_det``, if
        given, is the frame-0 gradient already computed (it depends on f₀ only)."""
        if g_det is None:
            g_det = self.detection_gradients(frames)
        return ifga_costs(g_ada, g_det)

    def frame0_losses(self, theta_i: Params, frames: TaskFrames) -> Tensor:
        """L_det(θᵢ, [f₀]) of every task (B,) under per-task θᵢ (leading dim B)."""
        out = frame(self.decode(theta_i, first_frame(frames), per_task=True), 0)
        return torch.stack([self.detection_loss(task_slice(out, i), [f[0]])
                            for i, f in enumerate(frames.targets)])

    def policy_logits(self, frames: TaskFrames) -> Tensor:
        """P_int^ρ logits (B, F, A) after each given frame, from θ's (fixed) detections."""
        with torch.no_grad():
            out = self.decode(self.theta(), frames, per_task=False)
        return self.supervisor.policy(self.image_tokens(frames), out["embed"], out["logits"],
                                      out["boxes"])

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

    # --- the policy -----------------------------------------------------------------------
    def next_action(self, frames: TaskFrames | None, rng: np.random.Generator) -> int:
        if not self.learned_policy:
            return super().next_action(frames, rng)
        frames = frames.to(self.device)
        if (not self.training and frames.memory.shape[0] == 1
                and self.cfg.supervisor.policy_causal):  # earlier frames' work kept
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
        c, start, past = getattr(self, "_episode", None), 0, None
        if (c is not None and c["key"] == key and c["frames"] == n - 1
                and torch.equal(c["memory"], frames.memory[:, :n - 1])
                and (ref is None or torch.equal(c["ref"], ref[:, :n - 1]))):
            start, past = n - 1, c["past"]
        for f in range(start, n):
            one = frames.span(f, f + 1)
            out = self.decode(None, one, per_task=False)  # θ is the detector's own here
            logits, past = self.supervisor.policy_step(
                past, f, self.image_tokens(one), out["embed"], out["logits"], out["boxes"])
        self._episode = {"key": key, "frames": n, "memory": frames.memory.clone(),
                         "ref": None if ref is None else ref.clone(), "past": past}
        return logits[0]
