import itertools

import pytest

from interactron.data.tree import build_tree
from interactron.sim.base import Action, Pose, apply_action


def free_step(pose: Pose, action: Action) -> Pose:
    return apply_action(pose, action, 0.25, 30.0)


def test_actions_move_and_turn() -> None:
    p = Pose(1.0, 2.0, 0.0)
    assert free_step(p, Action.MOVE_AHEAD) == Pose(1.25, 2.0, 0.0)
    assert free_step(p, Action.MOVE_BACK) == Pose(0.75, 2.0, 0.0)
    assert free_step(p, Action.ROTATE_LEFT).yaw == 30.0
    assert free_step(p, Action.ROTATE_RIGHT).yaw == 330.0
    up = free_step(Pose(0.0, 0.0, 90.0), Action.MOVE_AHEAD)
    assert up.x == pytest.approx(0.0, abs=1e-12) and up.y == pytest.approx(0.25)
    q = p
    for _ in range(12):
        q = free_step(q, Action.ROTATE_LEFT)
    assert q.key() == p.key()


def test_depth4_tree_has_153_distinct_states() -> None:
    tree = build_tree(Pose(0.0, 0.0, 0.0), 4, free_step)
    assert tree.num_states == 153  # the paper's figure for 30-degree turns
    assert tree.depth[0] == 0 and tree.depth.max() == 4
    assert len({p.key() for p in tree.poses}) == 153
    # Every state first reached before full depth is expanded; the leaves are not.
    expanded = tree.depth < 4
    assert (tree.transitions[expanded] >= 0).all() and (tree.transitions[~expanded] == -1).all()
    # Turning left then right returns to the start; ahead then back too.
    assert tree.follow([2, 3]) == [0, tree.transitions[0, 2], 0]
    assert tree.follow([0, 1])[-1] == 0
    # Every one of the 4^4 trajectories is answerable from the table.

    ends = {tree.follow(list(t))[-1] for t in itertools.product(range(4), repeat=4)}
    assert ends <= set(range(153))
    with pytest.raises(ValueError, match="longer than the tree"):
        tree.follow([0] * 5)


def test_blocked_moves_loop_back_and_shrink_the_tree() -> None:
    def walled(pose: Pose, action: Action) -> Pose | None:
        nxt = free_step(pose, action)
        return None if nxt.x > 0.3 else nxt  # a wall just ahead of the start

    tree = build_tree(Pose(0.0, 0.0, 0.0), 4, walled)
    assert tree.num_states < 153
    s1 = tree.transitions[0, Action.MOVE_AHEAD]
    assert tree.success[0, Action.MOVE_AHEAD] and tree.poses[s1].x == 0.25
    assert tree.transitions[s1, Action.MOVE_AHEAD] == s1  # blocked: stays in place
    assert not tree.success[s1, Action.MOVE_AHEAD]
    assert all(p.x <= 0.3 for p in tree.poses)

