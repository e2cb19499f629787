"""The supervisor: a GPT-style (pre-LN, GELU) transformer over the frames of a task.

Tokens are frame-major: each frame contributes its image tokens (the frozen encoder memory,
average-pooled to ``image_pool``² cells and projected) followed by its detection tokens (query
embedding ‖ class logits ‖ box, projected). Every slot has a learned positional embedding.
Heads read the outputs: ``loss_head`` gives one vector per detection token (the learned loss
is the L2 norm of all of them), ``fuse_*`` decode frame 0's detection tokens into class and box
corrections (the multi-frame baseline), and ``policy_head`` maps policy tokens to action logits.
A supervisor holds only the heads its method uses (:data:`HEADS`).
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from interactron.config import SupervisorConfig
from interactron.models.attention import GELU, attention

HEADS = {  # a head -> the supervisor's modules and parameters it consists of
    "loss": ("loss_head",),
    "fuse": ("fuse_class", "fuse_box"),
    "policy": ("policy_tokens", "policy_head"),
}


class Block(nn.Module):
    """Pre-LN transformer block: x + attn(ln(x)), then x + mlp(ln(x))."""

    def __init__(self, width: int, n_heads: int, mlp_ratio: int, dropout: float) -> None:
        super().__init__()
        if width % n_heads:
            raise ValueError(f"supervisor width {width} is not divisible by n_heads {n_heads}")
        self.n_heads, self.dropout = n_heads, dropout
        self.ln1, self.ln2 = nn.LayerNorm(width), nn.LayerNorm(width)
        self.qkv, self.proj = nn.Linear(width, 3 * width), nn.Linear(width, width)
        self.mlp = nn.Sequential(nn.Linear(width, mlp_ratio * width), GELU(),
                                 nn.Linear(mlp_ratio * width, width))
        self.drop = nn.Dropout(dropout)

    def forward(self, x: Tensor, mask: Tensor | None = None) -> Tensor:
        b, t, w = x.shape
        h = self.n_heads
        # (B, T, 3·w) -> q, k, v each (B, heads, T, w / heads)
        q, k, v = self.qkv(self.ln1(x)).reshape(b, t, 3, h, w // h).permute(2, 0, 3, 1, 4)
        att = attention(q, k, v, mask, self.dropout, self.training)  # twice differentiable
        x = x + self.drop(self.proj(att.transpose(1, 2).reshape(b, t, w)))  # heads joined
        return x + self.drop(self.mlp(self.ln2(x)))

    def rows_forward(self, x: Tensor, rows: Tensor) -> Tensor:
        """``forward(x)[:, rows]`` (no mask) computing only those rows: every token is still a
        key and a value, but only the rows' queries, projection and MLP are run."""
        b, t, w = x.shape
        h, n = self.n_heads, len(rows)
        hx = self.ln1(x)
        q = F.linear(hx[:, rows], self.qkv.weight[:w], self.qkv.bias[:w])
        k, v = F.linear(hx, self.qkv.weight[w:], self.qkv.bias[w:]).reshape(
            b, t, 2, h, w // h).permute(2, 0, 3, 1, 4)
        att = attention(q.reshape(b, n, h, w // h).transpose(1, 2), k, v, None, self.dropout,
                        self.training)
        x = x[:, rows] + self.drop(self.proj(att.transpose(1, 2).reshape(b, n, w)))
        return x + self.drop(self.mlp(self.ln2(x)))

    def step(self, x: Tensor, past: tuple[Tensor, Tensor] | None, last: bool = False
             ) -> tuple[Tensor, tuple[Tensor, Tensor]]:
        """``forward`` for one more block of tokens that sees the earlier blocks' keys and
        values ``past`` (and itself), as under a block-causal mask; returns them extended.
        ``last``: only the last token's output is wanted (every token is still a key and a
        value), so only its query, projection and MLP are run."""
        b, t, w = x.shape
        h = self.n_heads
        q, k, v = self.qkv(self.ln1(x)).reshape(b, t, 3, h, w // h).permute(2, 0, 3, 1, 4)
        if past is not None:
            k, v = torch.cat([past[0], k], 2), torch.cat([past[1], v], 2)
        if last:
            x, q, t = x[:, -1:], q[:, :, -1:], 1
        att = attention(q, k, v, None, self.dropout, self.training)
        x = x + self.drop(self.proj(att.transpose(1, 2).reshape(b, t, w)))
        return x + self.drop(self.mlp(self.ln2(x))), (k, v)


def head(width: int, out: int, layers: int, activation: str = "gelu") -> nn.Sequential:
    """``layers`` linear layers of hidden size ``width`` separated by GELU (or ReLU)."""
    mods: list[nn.Module] = []
    for i in range(layers):
        mods.append(nn.Linear(width, out if i == layers - 1 else width))
        if i < layers - 1:
            mods.append(GELU() if activation == "gelu" else nn.ReLU())
    return nn.Sequential(*mods)


class Supervisor(nn.Module):
    """Learned loss (and fusion / policy heads) over ``frames`` frames of a task.

    Sizes come from the config and the detector: ``d_model`` (memory and query width),
    ``class_dim`` (logit width), ``num_queries`` and the encoder's ``grid`` side. ``heads``:
    the heads of :data:`HEADS` the method uses; only those are held (trained and saved).
    """

    def __init__(self, cfg: SupervisorConfig, frames: int, d_model: int, class_dim: int,
                 num_queries: int, grid: int, n_actions: int = 4,
                 heads: tuple[str, ...] = tuple(HEADS)) -> None:
        super().__init__()
        self.cfg, self.frames, self.grid, self.heads = cfg, frames, grid, heads
        self.pool = cfg.image_pool or grid  # validated: image_pool <= grid
        self.image_tokens, self.det_tokens = self.pool ** 2, num_queries
        self.frame_tokens = self.image_tokens + self.det_tokens
        w = cfg.width
        self.image_embed = nn.Linear(d_model, w)
        self.det_embed = nn.Linear(d_model + class_dim + 4, w)
        self.pos = nn.Parameter(torch.zeros(frames * self.frame_tokens, w))
        n_tokens = cfg.policy_tokens or max(frames - 1, 1)  # one after each decision (or frame)
        tokens = nn.Parameter(torch.zeros(n_tokens, w))
        nn.init.normal_(self.pos, std=0.02)
        nn.init.normal_(tokens, std=0.02)
        if "policy" in heads:
            self.policy_tokens = tokens
        self.drop = nn.Dropout(cfg.dropout)
        self.blocks = nn.ModuleList(Block(w, cfg.n_heads, cfg.mlp_ratio, cfg.dropout)
                                    for _ in range(cfg.layers))
        self.ln_f = nn.LayerNorm(w)
        # every head is initialised, always in this order, so that the random initialisation
        # of each part does not depend on which heads a method keeps; the unused are dropped
        act = cfg.head_activation
        made = {"loss_head": head(w, cfg.loss_dim, cfg.head_layers, act),
                "fuse_class": head(w, class_dim, cfg.head_layers, act),
                "fuse_box": head(w, 4, cfg.head_layers, act),
                "policy_head": head(w, n_actions, cfg.head_layers, act)}
        for name in ("fuse_class", "fuse_box"):  # they start as the identity correction
            nn.init.zeros_(made[name][-1].weight)
            nn.init.zeros_(made[name][-1].bias)
        for name, module in made.items():
            if any(name in HEADS[h] for h in heads):
                setattr(self, name, module)
        if cfg.out_proj:  # made last: the other parts' initialisation stays as without it
            self.out_proj = nn.Linear(w, w, bias=False)

    def final(self, x: Tensor) -> Tensor:
        """The last norm (and ``out_proj``, where configured): what the heads read."""
        x = self.ln_f(x)
        return self.out_proj(x) if self.cfg.out_proj else x

    def with_policy_tokens(self, x: Tensor, n: int | None = None) -> Tensor:
        """``x`` (B, T, width) followed by the first ``n`` (default: all) policy tokens."""
        tokens = self.policy_tokens[:n]
        return torch.cat([x, tokens[None].expand(x.shape[0], -1, -1)], 1)

    def pooled(self, memory: Tensor) -> Tensor:
        """(..., grid², d) encoder memory -> (..., pool², d) average-pooled image tokens."""
        if self.pool == self.grid:
            return memory
        lead, d = memory.shape[:-2], memory.shape[-1]
        m = memory.reshape(-1, self.grid, self.grid, d).permute(0, 3, 1, 2)  # (N, d, g, g)
        m = F.adaptive_avg_pool2d(m, self.pool).flatten(2).transpose(1, 2)  # (N, pool², d)
        return m.reshape(*lead, self.image_tokens, d)

    def tokens(self, images: Tensor, embed: Tensor, logits: Tensor, boxes: Tensor,
               first: int = 0) -> Tensor:
        """Frame-major input sequence (B, F·(P+Q), width) with positions added.

        ``images`` (B, F, P, d) pooled memory; ``embed``/``logits``/``boxes`` (B, F, Q, ·);
        ``first``: the index of the first of these frames in the task.
        """
        b, f = images.shape[:2]
        img = self.image_embed(images)  # (B, F, P, width)
        det = self.det_embed(torch.cat([embed, logits, boxes], -1))  # (B, F, Q, width)
        x = torch.cat([img, det], 2)  # (B, F, P+Q, width)
        x = x.reshape(b, f * self.frame_tokens, -1)  # frame-major
        start = first * self.frame_tokens
        return self.drop(x + self.pos[start:start + x.shape[1]])

    def encode(self, x: Tensor, mask: Tensor | None = None) -> Tensor:
        for block in self.blocks:
            x = block(x, mask)
        return self.final(x)

    def forward(self, images: Tensor, embed: Tensor, logits: Tensor, boxes: Tensor) -> Tensor:
        """Bidirectional pass over all frames: output tokens (B, F, P+Q, width)."""
        b, f = images.shape[:2]
        out = self.encode(self.tokens(images, embed, logits, boxes))
        return out.reshape(b, f, self.frame_tokens, -1)

    def learned_loss(self, images: Tensor, embed: Tensor, logits: Tensor, boxes: Tensor
                     ) -> Tensor:
        """L_ada per task (B,): the L2 norm of the loss head over every detection token. The
        last block's image-token outputs are never read, so it runs for detection tokens only
        (:meth:`Block.rows_forward`). With ``policy_in_loss`` the policy tokens follow the
        frames' tokens in the same bidirectional pass (the authors' code)."""
        b, f = images.shape[:2]
        x = self.tokens(images, embed, logits, boxes)
        if self.cfg.policy_in_loss and "policy" in self.heads:
            x = self.with_policy_tokens(x)
        for block in self.blocks[:-1]:
            x = block(x)
        det = (torch.arange(f, device=x.device)[:, None] * self.frame_tokens + self.image_tokens
               + torch.arange(self.det_tokens, device=x.device)).flatten()
        out = self.final(self.blocks[-1].rows_forward(x, det)).reshape(b, f, self.det_tokens, -1)
        return self.loss_head(out).flatten(1).norm(dim=1)  # (B, F·Q·loss_dim) -> (B,)

    def policy_mask(self, frames: int) -> Tensor:
        """Block-causal mask (True = may attend) of the policy sequence of ``frames`` frames.

        Frame f's tokens and the policy token after it see the tokens of frames ≤ f only, so
        the action chosen after frame f cannot depend on later frames: training with this mask
        computes exactly what step-by-step inference computes.
        """
        frame_of = torch.cat([torch.full((self.frame_tokens,), f) for f in range(frames)]
                             + [torch.arange(frames)])
        return frame_of[None, :] <= frame_of[:, None]

    def policy(self, images: Tensor, embed: Tensor, logits: Tensor, boxes: Tensor) -> Tensor:
        """Action logits (B, F, A): one policy token after each of the F frames given.

        The logits after frame t depend on frames ≤ t only (see :meth:`policy_mask`); without
        ``policy_causal``, every policy token is in one bidirectional pass and sees every frame
        given (the authors' code).
        """
        f = images.shape[1]
        if f > len(self.policy_tokens):
            raise ValueError(f"the policy decides {len(self.policy_tokens)} steps; got {f} "
                             "frames to decide after")
        x = self.tokens(images, embed, logits, boxes)  # (B, F·(P+Q), width)
        if not self.cfg.policy_causal:
            out = self.encode(self.with_policy_tokens(x))[:, f * self.frame_tokens:][:, :f]
            return self.policy_head(out)  # (B, F, A)
        x = self.with_policy_tokens(x, f)  # + F tokens
        out = self.encode(x, self.policy_mask(f).to(x.device))[:, f * self.frame_tokens:]
        return self.policy_head(out)  # (B, F, width) -> (B, F, A)

    def policy_step(self, past: list[tuple[Tensor, Tensor]] | None, frame: int, images: Tensor,
                    embed: Tensor, logits: Tensor, boxes: Tensor
                    ) -> tuple[Tensor, list[tuple[Tensor, Tensor]]]:
        """:meth:`policy`'s logits (B, A) after frame ``frame`` from that frame alone (inputs
        (B, 1, ·, ·)) and ``past``, every block's keys and values of the frames before it (None
        for frame 0); returns them with this frame's added. Frame f's tokens and policy token f
        form one block that sees the blocks before it and itself: exactly the block-causal mask
        of :meth:`policy_mask`, so the earlier frames need not be run again (equal to round-off:
        the sums run over the same terms in another order)."""
        b = images.shape[0]
        if not self.cfg.policy_causal:
            raise ValueError("policy_step needs a block-causal policy (supervisor.policy_causal)"
                             "; call policy on the frames seen so far")
        if frame >= len(self.policy_tokens):
            raise ValueError(f"the policy decides {len(self.policy_tokens)} steps; got frame "
                             f"{frame}")
        x = self.tokens(images, embed, logits, boxes, first=frame)
        x = torch.cat([x, self.policy_tokens[frame:frame + 1][None].expand(b, -1, -1)], 1)
        kv = []
        for i, block in enumerate(self.blocks):  # the last block: the policy token's row only
            x, new = block.step(x, None if past is None else past[i],
                                last=i == len(self.blocks) - 1)
            kv.append(new)
        return self.policy_head(self.final(x[:, -1])), kv

    def fuse(self, images: Tensor, embed: Tensor, logits: Tensor, boxes: Tensor
             ) -> tuple[Tensor, Tensor]:
        """Multi-frame fusion: (logit, box-in-logit-space) corrections for frame 0's queries."""
        out = self.forward(images, embed, logits, boxes)[:, 0, self.image_tokens:]
        return self.fuse_class(out), self.fuse_box(out)  # (B, Q, C), (B, Q, 4)
