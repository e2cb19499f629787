"""The view_fusion experiment's network: it starts at the frozen detector, sees the later views
only through its attention, and reads poses in frame 0's camera frame."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from interactron.experiments.view_fusion import (
    PAIR,
    Fusion,
    auc,
    box_appearance,
    candidate_mask,
    objective,
    relative_pose,
)

Q, C, D = 5, 3, 7  # queries, classes, token width


def batch(seed: int, frames: int = 3) -> tuple[torch.Tensor, torch.Tensor]:
    g = torch.Generator().manual_seed(seed)
    return (torch.randn(2, frames, Q, D, generator=g),
            torch.randn(2, Q, (frames - 1) * Q, len(PAIR), generator=g))


def test_starts_at_zero_and_hides_the_views_when_asked() -> None:
    torch.manual_seed(0)
    net = Fusion(D, C).eval()
    tokens, pairs = batch(0)
    assert torch.equal(net(tokens, pairs), torch.zeros(2, Q, C))
    torch.nn.init.normal_(net.out.weight)  # as after training: the output depends on inputs
    other, other_pairs = batch(1)
    other[:, 0] = tokens[:, 0]  # same frame 0, different later views and pairs
    with torch.no_grad():
        hidden = net(tokens, pairs, views=False), net(other, other_pairs, views=False)
        seen = net(tokens, pairs), net(other, other_pairs)
    torch.testing.assert_close(hidden[0], hidden[1])
    assert (seen[0] - seen[1]).abs().max() > 1e-3


def test_relative_pose_is_in_frame_zeros_camera() -> None:
    pose0 = np.array([1.0, 2.0, 90.0])  # facing +y
    assert relative_pose(pose0, np.array([1.0, 2.5, 90.0])) == pytest.approx([0.5, 0, 0, 1],
                                                                              abs=1e-9)
    assert relative_pose(pose0, np.array([0.0, 2.0, 120.0])) == pytest.approx(
        [0, 1.0, 0.5, np.cos(np.pi / 6)], abs=1e-9)  # 1 m to the left, turned 30° left


def test_candidate_mask_keeps_the_pairs_above_the_floor() -> None:
    logits = torch.logit(torch.tensor([[0.01, 0.03, 0.5]]))
    assert candidate_mask(logits, 0.02).tolist() == [[0.0, 1.0, 1.0]]


def test_the_rank_objective_falls_as_the_marked_pairs_rise_above_the_others() -> None:
    target = torch.tensor([1.0, 0.0, 0.0, 1.0])
    below = objective(torch.tensor([-2.0, 1.0, 0.5, -1.0]), target, "rank")
    above = objective(torch.tensor([4.0, 1.0, 0.5, 5.0]), target, "rank")
    assert above < 0.05 < 1.0 < below
    focal = objective(torch.tensor([-2.0, 1.0, 0.5, -1.0]), target, "focal")
    assert focal > objective(torch.tensor([4.0, -3.0, -3.0, 5.0]), target, "focal") * 10


def test_the_association_output_is_one_logit_a_pair_and_biases_the_attention() -> None:
    torch.manual_seed(0)
    net = Fusion(D, C, assoc=True).eval()
    torch.nn.init.normal_(net.out.weight)
    tokens, pairs = batch(0)
    with torch.no_grad():
        before = net(tokens, pairs)
        assert net.association.shape == (2, Q, 2 * Q)
        net.bias[-1].bias[-1] += 5.0  # raise only the association channel
        after = net(tokens, pairs)
    assert (before - after).abs().max() > 1e-4


def test_box_appearance_averages_the_cells_under_the_box() -> None:
    memory = torch.zeros(1, 16, 2)  # a 4 x 4 grid, row-major
    memory[0, :, 0] = 1.0
    memory[0, [0, 1, 4, 5], 1] = 3.0  # the top-left quarter looks different
    boxes = torch.tensor([[[0.25, 0.25, 0.5, 0.5], [0.75, 0.75, 0.5, 0.5],
                           [0.9, 0.1, 0.01, 0.01]]])  # top-left, bottom-right, a tiny one
    look = box_appearance(memory, boxes)
    torch.testing.assert_close(look[0, 0], torch.nn.functional.normalize(
        torch.tensor([1.0, 3.0]), dim=0))
    torch.testing.assert_close(look[0, 1], torch.tensor([1.0, 0.0]))
    torch.testing.assert_close(look[0, 2], torch.tensor([1.0, 0.0]))  # its nearest cell


def test_auc_is_the_chance_a_same_pair_outranks_another() -> None:
    same = np.array([True, False, True, False])
    assert auc(same, np.array([0.9, 0.1, 0.8, 0.2])) == 1.0
    assert auc(same, np.array([0.1, 0.9, 0.2, 0.8])) == 0.0
    assert auc(same, np.array([0.9, 0.5, 0.1, 0.5])) == 0.5
