"""Action trees: every trajectory of n actions from a start pose, states deduplicated by pose."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from interactron.sim.base import Action, Pose

NUM_ACTIONS = len(Action)


@dataclass
class ActionTree:
    """Distinct states reached from state 0 within ``depth`` actions.

    ``transitions[s, a]`` is the state action ``a`` leads to from ``s`` (-1 for states first
    reached at full depth, which are never expanded); ``success[s, a]`` says whether the move
    was possible (a blocked move leads back to ``s``). ``depth[s]`` is the fewest actions to ``s``.
    """

    poses: list[Pose]
    transitions: np.ndarray  # (S, 4) int32
    success: np.ndarray  # (S, 4) bool
    depth: np.ndarray  # (S,) int8

    @property
    def num_states(self) -> int:
        return len(self.poses)

    def follow(self, actions: list[int] | tuple[int, ...]) -> list[int]:
        return follow(self.transitions, actions)


def follow(transitions: np.ndarray, actions: list[int] | tuple[int, ...]) -> list[int]:
    """States a trajectory visits in a transition table, starting with state 0."""
    states = [0]
    for a in actions:
        nxt = int(transitions[states[-1], a])
        if nxt < 0:
            raise ValueError(f"trajectory {list(actions)} is longer than the tree's depth")
        states.append(nxt)
    return states


def build_tree(start: Pose, depth: int, step: Callable[[Pose, Action], Pose | None]) -> ActionTree:
    """Breadth-first expansion; ``step(pose, action)`` returns the next pose or None if blocked."""
    poses = [start]
    index = {start.key(): 0}
    depths = [0]
    rows: list[list[int]] = []
    ok: list[list[bool]] = []
    frontier = [0]
    for level in range(depth):
        nxt_frontier = []
        for s in frontier:
            row, row_ok = [], []
            for a in Action:
                nxt = step(poses[s], a)
                if nxt is None:
                    row.append(s)
                    row_ok.append(False)
                    continue
                key = nxt.key()
                if key not in index:
                    index[key] = len(poses)
                    poses.append(nxt)
                    depths.append(level + 1)
                    nxt_frontier.append(index[key])
                row.append(index[key])
                row_ok.append(True)
            while len(rows) <= s:
                rows.append([-1] * NUM_ACTIONS)
                ok.append([False] * NUM_ACTIONS)
            rows[s], ok[s] = row, row_ok
        frontier = nxt_frontier
    while len(rows) < len(poses):
        rows.append([-1] * NUM_ACTIONS)
        ok.append([False] * NUM_ACTIONS)
    return ActionTree(poses, np.array(rows, np.int32).reshape(-1, NUM_ACTIONS),
                      np.array(ok, bool).reshape(-1, NUM_ACTIONS), np.array(depths, np.int8))
