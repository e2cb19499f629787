"""The learned policy's bookkeeping: the table of trajectory costs, P_exp read from it, and the
exhaustive exploration order of training (Interactron's, paper Section 4.3).

Training does not follow the policy: every task visits its Aⁿ trajectories in a per-task
random order, ``train.explore_per_step`` a step, and the table keeps the latest cost of each
(task, trajectory); P_exp after a prefix is the action that starts its best recorded completion.
"""

from __future__ import annotations

import numpy as np
import torch
from torch import Tensor

from interactron.frames import TaskFrames

EXPLORE_STREAM = 11  # rng stream of the per-task exploration order


class PolicyTable:
    """Mixed into a method with ``n_actions``, ``depth``, ``learned_policy`` and ``cfg``."""

    cost_table: Tensor

    def init_table(self, train_tasks: int) -> None:
        """The latest cost per (task, trajectory); NaN = not recorded yet (a buffer: saved)."""
        self.register_buffer("cost_table", torch.full(  # type: ignore[attr-defined]
            (train_tasks, self.n_actions ** self.depth), float("nan"), dtype=torch.float64))

    def trajectory_index(self, actions: list[int]) -> int:
        """Row of ``actions`` in the table: the actions read as base-A digits."""
        return int(np.ravel_multi_index(actions, (self.n_actions,) * self.depth))

    def expert_distribution(self, task: int, actions: list[int]) -> Tensor:
        """P_exp along ``actions`` as a distribution (depth, A): after each prefix, uniform
        over the actions whose best recorded completion has the lowest cost (one action,
        unless costs tie exactly, as costs made of counts can); a row of zeros where no
        completion of the prefix was recorded."""
        costs = self.cost_table[task].reshape((self.n_actions,) * self.depth)
        out = torch.zeros(self.depth, self.n_actions)
        for t in range(self.depth):
            sub = costs[tuple(actions[:t])].reshape(self.n_actions, -1)
            sub = torch.where(torch.isnan(sub), torch.inf, sub).min(1).values
            if torch.isfinite(sub).any():
                best = (sub == sub.min()).float()
                out[t] = best / best.sum()
        return out

    def cost_updates(self, frames: TaskFrames, costs: Tensor) -> list[tuple[int, int, float]]:
        """(task, trajectory row, cost) of each of the frames' trajectories."""
        if frames.tasks is None or frames.actions is None:
            raise ValueError("policy training needs the tasks and actions of the frames")
        return [(task, self.trajectory_index(actions), c) for task, actions, c in
                zip(frames.tasks, frames.actions, costs.tolist(), strict=True)]

    def record_costs(self, slices: list[list[tuple[int, int, float]]]) -> None:
        """Store the latest cost of each trajectory in the table (revisits overwrite), the
        updates of every slice of the batch in batch order: the table is then the same in
        every process, and the same as one process's with the whole batch."""
        for updates in slices:
            for task, row, c in updates:
                self.cost_table[task, row] = c

    def coverage(self) -> float:
        """Fraction of (task, trajectory) pairs with a recorded cost."""
        return float((~torch.isnan(self.cost_table)).float().mean()) if self.cost_table.numel() \
            else 0.0

    def training_actions(self, task: int, epoch: int, depth: int, rng: np.random.Generator
                         ) -> list[list[int]] | None:
        """Exhaustive exploration: a per-task random order of all Aⁿ trajectories, walked
        ``explore_per_step`` at a time (the first is trained on, the others only scored), so
        after Aⁿ / explore_per_step epochs every trajectory of every task has been visited;
        None (follow the policy) without a learned policy."""
        if not self.learned_policy:
            return None
        n, k = self.n_actions ** depth, self.cfg.train.explore_per_step
        order = np.random.default_rng([self.cfg.seed, EXPLORE_STREAM, task]).permutation(n)
        return [[int(a) for a in np.unravel_index(order[(epoch * k + j) % n],
                                                  (self.n_actions,) * depth)]
                for j in range(min(k, n))]
