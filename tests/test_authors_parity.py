"""The paper preset computes what the authors' code computes (issue 50, part 3).

Seeded random weights in the authors' key layout (tests/authors_weights.py) go through
``import-weights``' mapping into the paper preset's Interactron; on the same seeded frames its
numbers are compared with the authors' code's, run once at the commit the README names
(tests/fixtures/authors_parity/): (a) the DETR's logits and boxes of a batch of 5 frames at
300 px (the real R50-DC5, 6 + 6 layers, 1,235 classes); (b) the supervisor's learned loss of
the task; (c) frame 0's logits and boxes after one inner step, with their element clip
(``options.inner_clip``) and without it; (d) the policy's action logits.

Tolerance: both sides run float32 on the CPU with sums in other orders (torch's
nn.MultiheadAttention against the project's written-out attention, the supervisor's tokens
frame-major against theirs type-major), so they agree to round-off, not bit for bit: the
largest gap measured is 4e-6 on values up to 4 (the fixture's README). The bounds, atol 1e-5
plus rtol 1e-4, leave a few times that for other CPUs' kernels and stay 100 times below what
each architecture difference found moves the numbers by (1e-3 to 1: README).
"""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import numpy as np
import pytest
import torch

from interactron.config import load_config
from interactron.frames import TaskFrames
from interactron.options import hooks
from interactron.weights_import import (
    build_imported,
    imported_config,
    interactron_layout,
)

from .authors_weights import random_frames, random_state

ROOT = Path(__file__).resolve().parents[1]
FIXTURE = Path(__file__).parent / "fixtures" / "authors_parity" / "authors.npz"
RTOL, ATOL = 1e-4, 1e-5


def keep(logits: torch.Tensor, stride: int) -> dict[str, np.ndarray]:
    """What the fixture keeps of (…, C + 1) logits: every ``stride``-th column, the no-object
    column and each row's logsumexp (which every column enters)."""
    return {"logits": logits[..., ::stride].numpy(), "no_object": logits[..., -1].numpy(),
            "logsumexp": logits.logsumexp(-1).numpy()}


@pytest.fixture(scope="module")
def theirs() -> tuple[dict[str, np.ndarray], dict]:
    data = np.load(FIXTURE)
    return {k: data[k] for k in data.files if k != "meta"}, json.loads(str(data["meta"]))


@pytest.fixture(scope="module")
def ours(theirs: tuple[dict[str, np.ndarray], dict]) -> dict[str, np.ndarray]:
    """The paper preset's numbers on the fixture's seeded weights and frames."""
    torch.set_num_threads(1)
    _, meta = theirs
    cfg = imported_config(load_config(ROOT / "configs" / "paper.yaml"), "interactron",
                          lambda line: None)
    n = cfg.detector.num_classes
    state = random_state(interactron_layout(cfg, n))  # the authors' layout, seeded
    _, method = build_imported(state, "interactron", cfg, n, "parity", lambda line: None)
    return run(method, meta)


def run(method, meta: dict) -> dict[str, np.ndarray]:
    """(a)–(d) of the imported method, named as in the fixture."""
    res: dict[str, np.ndarray] = {}
    stride = meta["class_stride"]
    images = random_frames(meta["frames"], meta["image_size"])
    with torch.no_grad():
        enc = method.detector.encode(images)
        out = method.detector.decode(enc)
    res.update({f"a_{k}": v for k, v in keep(out["logits"], stride).items()})
    res["a_boxes"] = out["boxes"].numpy()
    res["a_memory_rows"] = enc["memory"][:, ::meta["memory_row_stride"]].numpy()
    frames = TaskFrames(enc["memory"][None], None, [])
    with torch.no_grad():
        dets = method.decode(method.theta(), frames, per_task=False)
        tokens = method.image_tokens(frames)
        res["b_loss"] = method.hooks.inner_loss(method.supervisor, tokens, dets)[0].numpy()
        res["d_actions"] = method.supervisor.policy(tokens, dets["embed"], dets["logits"],
                                                    dets["boxes"])[0, :-1].numpy()
    for name, clip in (("clip", meta["clip"]), ("noclip", 0.0)):
        cfg = method.cfg
        method.cfg = dataclasses.replace(cfg, adapt=dataclasses.replace(
            cfg.adapt, alpha=meta["alpha"]), options=dataclasses.replace(
            cfg.options, inner_clip=clip))
        method.hooks = hooks(method.cfg)
        with torch.no_grad():
            adapted = method.predict(frames)
        res.update({f"c_{name}_{k}": v[0] for k, v in keep(adapted["logits"], stride).items()})
        res[f"c_{name}_boxes"] = adapted["boxes"][0].numpy()
        method.cfg = cfg
    res["c_grad_count"] = np.array(sum(v.numel() for v in method.theta().values()))
    return res


def close(name: str, ours: dict[str, np.ndarray], theirs: dict[str, np.ndarray]) -> None:
    a, b = ours[name], theirs[name]
    assert a.shape == b.shape, f"{name}: shape {a.shape} vs the authors' {b.shape}"
    gap = np.abs(a - b).max()
    assert np.allclose(a, b, rtol=RTOL, atol=ATOL), f"{name}: max gap {gap:.3g}"


def test_a_detr_logits_and_boxes_of_a_batch_of_frames(ours, theirs) -> None:
    for name in ("a_logits", "a_no_object", "a_logsumexp", "a_boxes", "a_memory_rows"):
        close(name, ours, theirs[0])


def test_b_learned_loss_of_a_task(ours, theirs) -> None:
    close("b_loss", ours, theirs[0])


def test_c_frame0_after_one_inner_step_with_and_without_their_clip(ours, theirs) -> None:
    assert int(ours["c_grad_count"]) == int(theirs[0]["c_grad_count"])  # the same θ
    for variant in ("clip", "noclip"):
        for part in ("logits", "no_object", "logsumexp", "boxes"):
            close(f"c_{variant}_{part}", ours, theirs[0])
    moved = np.abs(theirs[0]["c_clip_logits"] - theirs[0]["c_noclip_logits"]).max()
    assert moved > 100 * ATOL, "the clip binds on some elements: the two cases differ"


def test_d_policy_action_logits(ours, theirs) -> None:
    close("d_actions", ours, theirs[0])


def test_the_authors_supervisor_options_do_what_they_say() -> None:
    """policy_causal false: decision 0 sees frame 4 (block-causal: it does not); policy tokens
    in the loss pass move the learned loss; the incremental policy refuses a bidirectional
    one. Tiny sizes, random weights."""
    from interactron.config import SupervisorConfig
    from interactron.models.supervisor import Supervisor

    torch.manual_seed(0)
    frames, d, classes, queries, grid = 5, 16, 6, 3, 2
    inputs = [torch.randn(1, frames, grid * grid, d), torch.randn(1, frames, queries, d),
              torch.randn(1, frames, queries, classes), torch.rand(1, frames, queries, 4)]
    later = [x.clone() for x in inputs]
    later[1][:, -1] += 1.0  # frame 4's detections change
    for causal in (True, False):
        cfg = SupervisorConfig(width=16, n_heads=4, image_pool=0, policy_causal=causal,
                               policy_tokens=frames)
        sup = Supervisor(cfg, frames, d, classes, queries, grid).eval()
        moved = (sup.policy(*inputs)[0, 0] - sup.policy(*later)[0, 0]).abs().max()
        assert (moved > 1e-4) == (not causal)
    with pytest.raises(ValueError, match="block-causal"):
        sup.policy_step(None, 0, *(x[:, :1] for x in inputs))
    losses = []
    for in_loss in (False, True):
        cfg = SupervisorConfig(width=16, n_heads=4, image_pool=0, policy_in_loss=in_loss)
        torch.manual_seed(1)
        losses.append(Supervisor(cfg, frames, d, classes, queries, grid).eval()
                      .learned_loss(*inputs))
    assert not torch.allclose(losses[0], losses[1])
