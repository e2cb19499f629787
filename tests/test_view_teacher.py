"""The view teacher: classes seen confidently in later views become frame-0 pseudo-labels."""

import numpy as np
import pytest
import torch

from interactron.models.view_loss import view_targets

from .test_methods import tiny_method


@pytest.mark.parametrize("later", [0.9, 0.3])
def test_view_targets_vouch_for_classes_seen_in_other_views(later: float) -> None:
    logits = torch.full((3, 4, 2), -6.0)  # frames x queries x classes
    logits[0, 0, 0] = 2.0  # frame 0 confident: class 0 on query 0
    logits[0, 2, 1] = -1.0  # frame 0 weak (0.27): class 1 on query 2
    logits[2, 1, 1] = float(torch.logit(torch.tensor(later)))  # class 1 in a later frame
    target, weight = view_targets(logits, threshold=0.5, floor=0.1)
    assert target[0, 0] == 1 and weight[0] > 0.8
    assert (target[2, 1] == 1) == (later >= 0.5)
    assert target.sum() == 1 + (later >= 0.5)
    if later >= 0.5:
        assert weight[2] == pytest.approx(later)


def test_a_zero_step_is_the_detector_and_a_step_raises_vouched_scores() -> None:
    method, frames = tiny_method("view-teacher", "view_teacher.lr=0.0", "view_teacher.floor=0.0",
                                 "view_teacher.threshold=0.0")
    single, _ = tiny_method("single-frame")
    with torch.no_grad():
        a, b = method.predict(frames), single.predict(frames)
    assert torch.equal(a["logits"], b["logits"])
    stepped, _ = tiny_method("view-teacher", "view_teacher.lr=0.5", "view_teacher.floor=0.0",
                             "view_teacher.threshold=0.0")
    with torch.no_grad():
        c = stepped.predict(frames)
        target, _ = view_targets(stepped.decode(stepped.theta(), frames, False)["logits"][0],
                                 0.0, 0.0)
    rise = (c["logits"][0] - b["logits"][0])[target.bool()]
    assert (rise > 0).float().mean() > 0.8, "the step pushes pseudo-labels' classes up"
    assert stepped.next_action(None, np.random.default_rng(0)) in range(4)
