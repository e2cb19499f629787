"""Sine positional encodings: of a feature grid (DETR) and of boxes (anchor queries)."""

from __future__ import annotations

import math

import torch
from torch import Tensor


def sine_embed(coords: Tensor, num_feats: int, temperature: float = 10000.0) -> Tensor:
    """Embed each coordinate in [0, 1] of ``coords`` (..., k) into ``num_feats`` sin/cos values."""
    return angle_embed(coords * 2 * math.pi, num_feats, temperature)


def angle_embed(angles: Tensor, num_feats: int, temperature: float = 10000.0) -> Tensor:
    """Embed each angle of ``angles`` (..., k) into ``num_feats`` interleaved sin/cos values of
    it over geometrically spaced wavelengths."""
    dim_t = torch.arange(num_feats, dtype=torch.float32, device=angles.device)
    dim_t = temperature ** (2 * torch.div(dim_t, 2, rounding_mode="floor") / num_feats)
    pos = angles[..., None] / dim_t
    pos = torch.stack([pos[..., 0::2].sin(), pos[..., 1::2].cos()], -1).flatten(-2)
    return pos.flatten(-2)  # (..., k * num_feats)


def grid_position(height: int, width: int, d_model: int, form: str = "centre") -> Tensor:
    """(H*W, d_model) encoding of a feature grid: y then x, each d_model / 2 features.

    ``form`` "centre": cell i at (i + ½) / n; "detr": DETR's normalised sine encoding of an
    unpadded image, i at (i + 1) / (n + 1e-6), in its float32 order of operations (its
    checkpoints were trained with it)."""
    if form == "detr":
        ys, xs = (_detr_angles(n) for n in (height, width))
        yy, xx = torch.meshgrid(ys, xs, indexing="ij")
        return angle_embed(torch.stack([yy, xx], -1).reshape(-1, 2), d_model // 2)
    ys = (torch.arange(height, dtype=torch.float32) + 0.5) / height
    xs = (torch.arange(width, dtype=torch.float32) + 0.5) / width
    yy, xx = torch.meshgrid(ys, xs, indexing="ij")
    return sine_embed(torch.stack([yy, xx], -1).reshape(-1, 2), d_model // 2)


def _detr_angles(n: int) -> Tensor:
    """DETR's angles of the n cells along one axis: cumulative count / (last + 1e-6) · 2π."""
    count = torch.arange(1, n + 1, dtype=torch.float32)
    return count / (count[-1:] + 1e-6) * (2 * math.pi)
