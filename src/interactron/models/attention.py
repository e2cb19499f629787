"""Scaled dot-product attention whose backward pass is itself differentiable, in few passes.

Second-order MAML differentiates the supervisor's attention twice: once for the inner step
(θᵢ = θ − α ∇θ L_ada, graph kept) and once more for the outer gradients. Written out as
``softmax(q kᵀ/√d) v``, autograd records every element-wise step of the first backward and
replays a generic derivative of each in the second, many passes over (heads × T × T) tensors
and many fresh allocations of that size. Here the first backward is one
:class:`torch.autograd.Function` (:class:`_AttentionBackward`) whose own backward is written
out by hand: the same matrix products autograd does, but a handful of in-place element-wise
passes instead of dozens, and only P (the probabilities), X = dP − rowsum(P ⊙ dP) and the
dropout mask kept between the passes.

The forward is the written-out attention, op for op (same values, same random draws); the
first derivatives are autograd's, op for op (so a first-order step, e.g. at test time, gives
the same numbers); only the second derivatives are computed differently, equal to round-off.

Under ``torch.func`` transforms (vmap, grad) the written-out version (:func:`written_out`) is
used: these kernels are for plain autograd. The tests check the two against each other.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import Tensor
from torch.autograd.function import once_differentiable


def _under_functorch(x: Tensor) -> bool:
    return torch._C._functorch.is_functorch_wrapped_tensor(x)


def written_out(q: Tensor, k: Tensor, v: Tensor, mask: Tensor | None, dropout: float,
                training: bool) -> Tensor:
    """softmax(q kᵀ/√d) v as plain tensor ops (autograd differentiates it any number of times)."""
    att = (q @ k.transpose(-2, -1)) * q.shape[-1] ** -0.5
    if mask is not None:  # True = may attend
        att = att.masked_fill(~mask, float("-inf"))
    return F.dropout(att.softmax(-1), dropout, training) @ v


def attention(q: Tensor, k: Tensor, v: Tensor, mask: Tensor | None = None,
              dropout: float = 0.0, training: bool = False) -> Tensor:
    """Multi-head attention ``softmax(q kᵀ/√d + mask) v`` with dropout on the probabilities.

    ``q`` (..., T, d), ``k``/``v`` (..., S, d); ``mask`` (T, S) bool, True = may attend.
    Values, random draws and first derivatives are those of :func:`written_out`.
    """
    if _under_functorch(q):
        return written_out(q, k, v, mask, dropout, training)
    p = dropout if training else 0.0
    blocked = None if mask is None else ~mask
    if not (torch.is_grad_enabled() and (q.requires_grad or k.requires_grad
                                         or v.requires_grad)):
        with torch.no_grad():
            return _forward(q, k, v, blocked, p)[0]
    return _Attention.apply(q, k, v, blocked, p)[0]


def _forward(q: Tensor, k: Tensor, v: Tensor, blocked: Tensor | None, p: float
             ) -> tuple[Tensor, Tensor, Tensor | None]:
    """Output, probabilities P and the dropout noise (0 or 1/(1-p); None without dropout),
    in place where the written-out version allocates (its values, bit for bit)."""
    att = q @ k.transpose(-2, -1)
    att.mul_(q.shape[-1] ** -0.5)
    if blocked is not None:
        att.masked_fill_(blocked, float("-inf"))
    torch.ops.aten._softmax.out(att, -1, False, out=att)
    if p > 0:  # F.dropout's draw: noise = bernoulli(1 - p) / (1 - p), out = P * noise
        noise = torch.empty_like(att).bernoulli_(1 - p).div_(1 - p)
        y = (att * noise) @ v
    else:
        noise, y = None, att @ v
    return y, att, noise


def _dropped(prob: Tensor, noise: Tensor | None) -> Tensor:
    """P ⊙ noise (the dropout's 0 or 1/(1-p)), the forward's values."""
    return prob if noise is None else prob * noise


def _undrop_(grad: Tensor, noise: Tensor | None) -> Tensor:
    """grad ⊙ noise in place (autograd's derivative of the dropout)."""
    return grad if noise is None else grad.mul_(noise)


def _t(x: Tensor) -> Tensor:
    return x.transpose(-2, -1)


class _Attention(torch.autograd.Function):
    """(q, k, v) -> (y, P). P is an output only so that the second-order pass can send P's
    cotangent back here, where it joins y's before the softmax and QKᵀ are differentiated."""

    @staticmethod
    def forward(ctx, q, k, v, blocked, p):
        y, prob, noise = _forward(q, k, v, blocked, p)
        ctx.save_for_backward(q, k, v, prob, y, noise)
        ctx.set_materialize_grads(False)
        return y, prob

    @staticmethod
    def backward(ctx, gy, gprob):
        q, k, v, prob, y, noise = ctx.saved_tensors
        if torch.is_grad_enabled():  # create_graph: a backward that is itself differentiable
            if gprob is not None:
                raise RuntimeError("attention: third derivatives are not implemented")
            if gy is None:
                return None, None, None, None, None
            dq, dk, dv = _AttentionBackward.apply(q, k, v, prob, y, gy, noise)
            return dq, dk, dv, None, None
        dq, dk, dv, _ = _first_backward(q, k, v, prob, gy, noise, gprob)
        return dq, dk, dv, None, None


def _first_backward(q: Tensor, k: Tensor, v: Tensor, prob: Tensor, gy: Tensor | None,
                    noise: Tensor | None, gprob: Tensor | None, keep_dprob: bool = False
                    ) -> tuple[Tensor | None, Tensor | None, Tensor | None, Tensor]:
    """Autograd's derivative of the written-out attention (its ops, its order), with an extra
    cotangent ``gprob`` on P; also returns dP (the softmax input's cotangent before the
    softmax backward), which the differentiable version keeps."""
    dv = None
    if gy is not None:
        dv = _t(_dropped(prob, noise)) @ gy
        dprob = _undrop_(gy @ _t(v), noise)
        if gprob is not None:
            dprob.add_(gprob)
    elif gprob is not None:
        dprob = gprob.clone()
    else:
        return None, None, None, prob.new_zeros(())
    if keep_dprob:
        ds = torch._softmax_backward_data(dprob, prob, -1, prob.dtype)
    else:  # the same kernel, written over dP (each row is read before it is written)
        ds = torch.ops.aten._softmax_backward_data.out(dprob, prob, -1, prob.dtype,
                                                       grad_input=dprob)
    ds.mul_(q.shape[-1] ** -0.5)
    return ds @ k, _t(_t(q) @ ds), dv, dprob


class _AttentionBackward(torch.autograd.Function):
    """(q, k, v, P, gy) -> (dq, dk, dv): the first backward, differentiable by hand.

    With s = 1/√d, noise the dropout's, dP = (gy vᵀ) ⊙ noise, D = rowsum(P ⊙ dP) (= rowsum(gy ⊙
    y)), X = dP − D, dS = s P ⊙ X: dq = dS k, dk = dSᵀ q, dv = (P ⊙ noise)ᵀ gy.
    """

    @staticmethod
    def forward(ctx, q, k, v, prob, y, gy, noise):
        dq, dk, dv, dprob = _first_backward(q, k, v, prob, gy, noise, None, True)
        d = (gy * y).sum(-1, keepdim=True)
        x = dprob.sub_(d)  # X = dP − D, in place: dP is not needed any more
        ctx.save_for_backward(q, k, v, prob, gy, noise, x, d)
        ctx.set_materialize_grads(False)
        return dq, dk, dv

    @staticmethod
    @once_differentiable
    def backward(ctx, gdq, gdk, gdv):
        q, k, v, prob, gy, noise, x, d = ctx.saved_tensors
        s = q.shape[-1] ** -0.5
        none = (None, None)
        # through dq = dS k and dk = dSᵀ q: the cotangent of dS (G) and the k / q terms
        g = gq = gk = None
        if gdq is not None or gdk is not None:
            ds = prob.mul(x).mul_(s)
            if gdq is not None and gdk is not None:  # gdq kᵀ + q gdkᵀ as one product
                g = torch.cat([gdq, q], -1).mul_(s) @ _t(torch.cat([k, gdk], -1))
            elif gdq is not None:
                g = (gdq * s) @ _t(k)
            else:
                g = (q * s) @ _t(gdk)
            if gdq is not None:
                gk = _t(ds) @ gdq
            if gdk is not None:
                gq = ds @ gdk
            del ds
        gprob = gdprob = None
        if g is not None:
            # dS = s P ⊙ (dP − rowsum(P ⊙ dP)): with G = s · cot(dS) (already scaled),
            # cot(dP) = P ⊙ (G − E), cot(P) = (G − E) ⊙ X − E ⊙ D, E = rowsum(G ⊙ P)
            e = (g * prob).sum(-1, keepdim=True)
            gdprob = torch._softmax_backward_data(g, prob, -1, prob.dtype)
            gprob = g.sub_(e).mul_(x).sub_(e * d)
            _undrop_(gdprob, noise)  # dP = (gy vᵀ) ⊙ noise
        ggy = gv = None
        if gdprob is not None:  # through gy vᵀ
            ggy = gdprob @ v
            gv = _t(gdprob) @ gy
        if gdv is not None:  # through dv = (P ⊙ noise)ᵀ gy
            pd = _dropped(prob, noise)
            ggy = pd @ gdv if ggy is None else ggy.add_(pd @ gdv)
            del pd
            if gprob is not None and noise is None:  # accumulate gy gdvᵀ in place
                t, n, dh = gprob.shape[-2], gprob.shape[-1], gy.shape[-1]
                gprob.view(-1, t, n).baddbmm_(gy.reshape(-1, t, dh),
                                              gdv.reshape(-1, n, dh).transpose(1, 2))
            else:
                gpd = _undrop_(gy @ _t(gdv), noise)
                gprob = gpd if gprob is None else gprob.add_(gpd)
        return (gq, gk, gv, gprob, None, ggy, *none)


# --- GELU ---------------------------------------------------------------------------------
_INV_SQRT_2PI = (2 * torch.pi) ** -0.5


def gelu(x: Tensor) -> Tensor:
    """Exact (erf) GELU, ``F.gelu``'s values and first derivative, with a hand-written second
    derivative (gelu''(x) = φ(x)(2 − x²)) in a few in-place passes instead of autograd's."""
    if _under_functorch(x) or not (torch.is_grad_enabled() and x.requires_grad):
        return F.gelu(x)
    return _Gelu.apply(x)


class GELU(torch.nn.Module):
    """``nn.GELU()`` (no parameters: the same state-dict keys) using :func:`gelu`."""

    def forward(self, x: Tensor) -> Tensor:
        return gelu(x)


class _Gelu(torch.autograd.Function):
    @staticmethod
    def forward(ctx, x):
        ctx.save_for_backward(x)
        return F.gelu(x)

    @staticmethod
    def backward(ctx, gy):
        (x,) = ctx.saved_tensors
        if torch.is_grad_enabled():
            return _GeluBackward.apply(x, gy)
        return torch.ops.aten.gelu_backward(gy, x)


class _GeluBackward(torch.autograd.Function):
    """(x, gy) -> gy · gelu'(x), autograd's kernel; differentiable once more by hand."""

    @staticmethod
    def forward(ctx, x, gy):
        ctx.save_for_backward(x, gy)
        return torch.ops.aten.gelu_backward(gy, x)

    @staticmethod
    @once_differentiable
    def backward(ctx, ggx):
        x, gy = ctx.saved_tensors
        ggy = torch.ops.aten.gelu_backward(ggx, x)  # ggx · gelu'(x)
        sq = x * x
        gx = sq.mul(-0.5).exp_().mul_(_INV_SQRT_2PI)  # φ(x)
        gx.mul_(sq.neg_().add_(2)).mul_(gy).mul_(ggx)  # φ(x)(2 − x²) · gy · ggx
        return gx, ggy
