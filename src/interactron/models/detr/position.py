"""Sine positional encodings: of a feature grid (DETR) and of boxes (anchor queries)."""

from __future__ import annotations

import math

import torch
from torch import Tensor


def sine_embed(coords: Tensor, num_feats: int, temperature: float = 10000.0) -> Tensor:
    """Embed each coordinate in [0, 1] of ``coords`` (..., k) into ``num_feats`` sin/cos values."""
    dim_t = torch.arange(num_feats, dtype=torch.float32, device=coords.device)
    dim_t = temperature ** (2 * torch.div(dim_t, 2, rounding_mode="floor") / num_feats)
    pos = coords[..., None] * 2 * math.pi / dim_t
    pos = torch.stack([pos[..., 0::2].sin(), pos[..., 1::2].cos()], -1).flatten(-2)
    return pos.flatten(-2)  # (..., k * num_feats)


def grid_position(height: int, width: int, d_model: int) -> Tensor:
    """(H*W, d_model) encoding of a feature grid: y then x, each d_model / 2 features."""
    ys = (torch.arange(height, dtype=torch.float32) + 0.5) / height
    xs = (torch.arange(width, dtype=torch.float32) + 0.5) / width
    yy, xx = torch.meshgrid(ys, xs, indexing="ij")
    return sine_embed(torch.stack([yy, xx], -1).reshape(-1, 2), d_model // 2)
