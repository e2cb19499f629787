"""The written-out reference of the inner step, which the fused production path is checked
against: per-task gradients by ``torch.func`` (under which attention is written out, op for
op) of the learned loss with every token through every supervisor block."""

from __future__ import annotations

from typing import Any

from torch import Tensor
from torch.func import grad, vmap


def written_out_learned_loss(sup: Any, images: Tensor, embed: Tensor, logits: Tensor,
                             boxes: Tensor) -> Tensor:
    """L_ada per task (B,): the loss head over every detection token of a full forward."""
    out = sup.forward(images, embed, logits, boxes)[:, :, sup.image_tokens:]
    return sup.loss_head(out).flatten(1).norm(dim=1)


class WrittenOut:
    """The supervisor as the inner-loss hook sees it, its learned loss written out."""

    def __init__(self, sup: Any) -> None:
        self.sup = sup

    def learned_loss(self, *args: Tensor) -> Tensor:
        return written_out_learned_loss(self.sup, *args)


def inner_gradients(method: Any, theta: dict[str, Tensor], frames: Any,
                    create_graph: bool = False) -> dict[str, Tensor]:
    """∇θ L_ada^φ(θ, Fᵢ) of every task by vmap(grad(·)) over tasks (leading dim B)."""
    def loss(th: dict[str, Tensor], memory: Tensor, ref: Tensor | None) -> Tensor:
        out = method.decode_task(th, memory, ref)
        return method.hooks.inner_loss(WrittenOut(method.supervisor),
                                       method.supervisor.pooled(memory)[None],
                                       {k: out[k][None] for k in ("embed", "logits", "boxes")})[0]

    dims = (None, 0, None if frames.ref is None else 0)
    grads = vmap(grad(loss), in_dims=dims, randomness="different")(theta, frames.memory,
                                                                   frames.ref)
    return grads if create_graph else {k: g.detach() for k, g in grads.items()}
