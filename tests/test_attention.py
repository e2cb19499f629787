"""The fused attention (models/attention.py) and the meta-step built on it: the same values as
the written-out implementation (tests/reference.py), derivatives checked numerically, the
policy's per-episode cache equal to the block-causal pass."""

from pathlib import Path

import numpy as np
import pytest
import torch
from torch.autograd import gradcheck, gradgradcheck

from interactron.frames import TaskFrames
from interactron.methods.base import frame
from interactron.models import attention

from . import reference
from .test_methods import tiny_method, train_supervisor_a_little

torch.set_num_threads(1)


def qkv(t: int = 5, s: int = 6, dtype: torch.dtype = torch.float64):
    g = torch.Generator().manual_seed(0)
    return [torch.randn(2, 3, n, 4, generator=g, dtype=dtype, requires_grad=True)
            for n in (t, s, s)]


def block_mask(t: int = 5, s: int = 6) -> torch.Tensor:
    g = torch.Generator().manual_seed(1)
    return (torch.rand(t, s, generator=g) > 0.4) | torch.eye(t, s, dtype=torch.bool)


@pytest.mark.parametrize("masked", [False, True])
@pytest.mark.parametrize("dropout", [0.0, 0.3])
def test_attention_gradcheck_and_gradgradcheck(masked: bool, dropout: float) -> None:
    mask = block_mask() if masked else None

    def fn(q, k, v):  # the same dropout draw on every call
        torch.manual_seed(5)
        return attention.attention(q, k, v, mask, dropout, training=True)

    inputs = qkv()
    assert gradcheck(fn, inputs)
    assert gradgradcheck(fn, inputs)


@pytest.mark.parametrize("masked", [False, True])
@pytest.mark.parametrize("dropout", [0.0, 0.3])
def test_attention_values_and_first_derivatives_are_the_written_out_ones(
        masked: bool, dropout: float) -> None:
    mask = block_mask() if masked else None
    q, k, v = qkv(dtype=torch.float32)
    gy = torch.randn(2, 3, 5, 4)
    outs = []
    for fn in (attention.attention, attention.written_out):
        torch.manual_seed(5)
        y = fn(q, k, v, mask, dropout, True)
        outs.append((y, *torch.autograd.grad(y, (q, k, v), gy)))
    for a, b in zip(*outs, strict=True):
        assert torch.equal(a, b) or torch.allclose(a, b, rtol=1e-6, atol=1e-7)
    assert torch.equal(outs[0][0], outs[1][0]), "the forward is op for op the written-out one"
    with torch.no_grad():
        torch.manual_seed(5)
        assert torch.equal(attention.attention(q, k, v, mask, dropout, True), outs[1][0])


def test_second_derivatives_equal_the_written_out_ones() -> None:
    q, k, v = qkv()
    gy = torch.randn(2, 3, 5, 4, dtype=torch.float64, requires_grad=True)
    w = [torch.randn_like(x) for x in (q, k, v)]
    res = []
    for fn in (attention.attention, attention.written_out):
        g = torch.autograd.grad(fn(q, k, v, block_mask(), 0.0, False), (q, k, v), gy,
                                create_graph=True)
        res.append(torch.autograd.grad(sum((a * b).sum() for a, b in zip(g, w, strict=True)),
                                       (q, k, v, gy)))
    for a, b in zip(*res, strict=True):
        torch.testing.assert_close(a, b, rtol=1e-12, atol=1e-12)


def meta_gradients(method, frames):
    method.zero_grad(set_to_none=True)
    logs = method.backward(frames, np.random.default_rng(0))
    return logs, {n: p.grad.clone() for n, p in method.named_parameters() if p.grad is not None}


def test_fused_meta_step_equals_the_written_out_one_and_theta_matches_finite_differences(
        monkeypatch) -> None:
    method, frames = tiny_method("interactron-rand", "adapt.alpha=0.05",
                                 "detector.box_refine=false", dtype=torch.float64)
    train_supervisor_a_little(method, frames)
    logs_new, new = meta_gradients(method, frames)
    with monkeypatch.context() as m:
        m.setattr(method, "inner_gradients",
                  lambda th, fr, create_graph: reference.inner_gradients(method, th, fr,
                                                                         create_graph))
        logs_old, old = meta_gradients(method, frames)
    assert logs_new == pytest.approx(logs_old, rel=1e-12)
    assert old.keys() == new.keys()
    for n, g in new.items():
        if n.startswith("supervisor."):  # φ: the same meta-gradient, to float64 round-off
            torch.testing.assert_close(g, old[n], rtol=1e-8, atol=1e-12)
    # θ: the written-out vmap(grad) inner step differs from finite differences by ~1e-4
    # (relative) in its second-order term; the fused path's matches them to round-off
    theta = method.theta()
    gen = torch.Generator().manual_seed(3)
    direction = {k: torch.randn(v.shape, generator=gen, dtype=v.dtype) for k, v in theta.items()}

    def loss_theta(th):
        th_i = method.adapt(th, frames, create_graph=False)
        out = method.decode(th_i, frames, per_task=True)
        return method.detection_loss(frame(out, 0), [f[0] for f in frames.targets]).item()

    eps = 1e-6
    with torch.no_grad():
        numeric = (loss_theta({k: v + eps * direction[k] for k, v in theta.items()})
                   - loss_theta({k: v - eps * direction[k] for k, v in theta.items()})) / (2 * eps)
    analytic = sum((new[f"detector.head.{k}"] * d).sum() for k, d in direction.items()).item()
    assert analytic == pytest.approx(numeric, rel=1e-7)


def test_first_order_inner_step_equals_the_written_out_one() -> None:
    method, frames = tiny_method("interactron-rand", "adapt.alpha=0.05", dtype=torch.float64)
    theta = {k: v.detach() for k, v in method.theta().items()}
    old = reference.inner_gradients(method, theta, frames)
    new = method.inner_gradients(theta, frames, create_graph=False)
    for k in old:
        torch.testing.assert_close(new[k], old[k], rtol=1e-12, atol=1e-14)


def test_the_policys_episode_cache_equals_the_block_causal_pass() -> None:
    method, frames = tiny_method("interactron", dtype=torch.float64)
    g = torch.Generator().manual_seed(2)
    with torch.no_grad():  # off the initialisation
        for p in method.supervisor.parameters():
            p.add_(0.1 * torch.randn(p.shape, generator=g, dtype=p.dtype))
    method.eval()
    one = TaskFrames(frames.memory[:1], frames.ref[:1], [])
    for n in range(1, frames.memory.shape[1]):
        seen = TaskFrames(one.memory[:, :n], one.ref[:, :n], [])
        want = method.policy_logits(seen)[0, -1]
        torch.testing.assert_close(method.episode_policy_logits(seen), want, rtol=1e-10,
                                   atol=1e-12)
        assert method._episode["frames"] == n
    with torch.no_grad():  # a weight changes: the kept keys and values are not used
        method.supervisor.blocks[0].qkv.weight.mul_(1.5)
    seen = TaskFrames(one.memory[:, :2], one.ref[:, :2], [])
    want = method.policy_logits(seen)[0, -1]
    torch.testing.assert_close(method.episode_policy_logits(seen), want, rtol=1e-10, atol=1e-12)
    other = TaskFrames(frames.memory[1:, :2], frames.ref[1:, :2], [])  # another episode
    want = method.policy_logits(other)[0, -1]
    torch.testing.assert_close(method.episode_policy_logits(other), want, rtol=1e-10,
                               atol=1e-12)


def test_keep_freed_memory() -> None:
    from interactron.allocator import keep_freed_memory

    assert keep_freed_memory() is keep_freed_memory()


def test_release_freed_memory_hands_free_heap_pages_back() -> None:
    """Big buffers freed between small objects that stay (the feature-cache build's pattern)
    remain resident until released; released, the resident set falls by most of them."""
    import sys

    from interactron.allocator import release_freed_memory

    if not sys.platform.startswith("linux"):
        pytest.skip("glibc's malloc_trim")

    def anon_mb() -> float:
        status = Path("/proc/self/status").read_text()
        return int(status.split("RssAnon:")[1].split()[0]) / 1024

    np.ones(1 << 18)  # a 2 MB block, freed at once: glibc serves the next ones from its heap
    kept, big = [], []
    for _ in range(100):
        big.append(np.ones(1 << 18))  # 2 MB, every page touched
        kept.append(np.ones(512))  # 4 kB from the same heap, between them
    start = anon_mb()
    del big
    freed = anon_mb()
    assert start - freed < 50, (start, freed)  # freed, but still resident
    assert release_freed_memory()
    assert freed - anon_mb() > 150, (freed, anon_mb())  # of the 200 MB freed
    assert len(kept) == 100


def test_gelu_gradcheck_gradgradcheck_and_values() -> None:
    x = torch.randn(3, 7, dtype=torch.float64, requires_grad=True) * 3
    x = x.detach().requires_grad_()
    assert gradcheck(attention.gelu, (x,))
    assert gradgradcheck(attention.gelu, (x,))
    y = torch.randn(4, 9, requires_grad=True)
    gy = torch.randn(4, 9)
    assert torch.equal(attention.gelu(y), torch.nn.functional.gelu(y))
    assert torch.equal(torch.autograd.grad(attention.gelu(y), y, gy)[0],
                       torch.autograd.grad(torch.nn.functional.gelu(y), y, gy)[0])
