"""Seeded random weights in the authors' key layout, and seeded random input frames: the same
numbers on every machine from a key name, its shape and a seed, so the parity test needs no
download and no copy of their code (tests/fixtures/authors_parity/README.md).

Each tensor comes from its own ``torch.Generator`` seeded by the seed and the CRC-32 of its
key, so it does not depend on which other keys a layout holds or on their order. Scales keep
a random ResNet-50 + DETR + GPT numerically tame (activations of order one, boxes away from
0 and 1): He-normal convolutions, 1/sqrt(fan-in) linear layers, frozen batch norms that shrink
each residual branch, layer norms near the identity.
"""

from __future__ import annotations

import zlib

import torch
import torch.nn.functional as F
from torch import Tensor

SEED = 2022
LOW_RES = 6  # frames: seeded LOW_RES x LOW_RES colours upsampled (image structure), plus noise
MEAN = torch.tensor([0.485, 0.456, 0.406])  # ImageNet statistics, as both codes normalise
STD = torch.tensor([0.229, 0.224, 0.225])


def scale(key: str) -> float:
    """Multiplier of a DETR linear weight's 1 / sqrt(fan-in): residual branches small (tokens
    stay distinct through the post-norm layers), cross-attention sharp and strong (queries
    read different places of the memory)."""
    if "multihead_attn." in key:
        return 3.0 if key.endswith("out_proj.weight") else 2.0
    return 0.3 if key.endswith(("out_proj.weight", "linear2.weight")) else 1.0


def generator(key: str, seed: int) -> torch.Generator:
    """The generator of one key: seeded by ``seed`` and the key's CRC-32."""
    return torch.Generator().manual_seed(seed * 2 ** 32 + zlib.crc32(key.encode()))


def is_frozen_bn(key: str) -> bool:
    """A FrozenBatchNorm2d buffer of the ResNet (bn1..3, the downsample's norm)."""
    return ".body." in key and (".bn" in key or "downsample.1." in key)


def random_value(key: str, shape: tuple[int, ...], seed: int = SEED) -> Tensor:
    """The seeded tensor of ``key`` (an authors' state-dict name) of ``shape``."""
    g = generator(key, seed)
    leaf = key.rsplit(".", 1)[-1]
    if key.endswith("attn.mask"):  # their GPT's mask buffer: bidirectional
        return torch.ones(shape)
    if is_frozen_bn(key):
        branch_end = ".bn3." in key  # the last norm of a residual branch: shrinks it
        lo, hi = {"weight": (0.2, 0.5) if branch_end else (0.5, 1.0), "bias": (-0.02, 0.02),
                  "running_mean": (-0.02, 0.02), "running_var": (0.5, 1.5)}[leaf]
        return lo + (hi - lo) * torch.rand(shape, generator=g)
    normal = torch.randn(shape, generator=g)
    if len(shape) == 4:  # convolutions: He-normal over the fan-in
        return normal * (2.0 / (shape[1] * shape[2] * shape[3])) ** 0.5
    if leaf == "weight" and len(shape) == 1:  # layer norms
        return 1.0 + 0.1 * normal
    if leaf == "bias":
        return 0.02 * normal
    if key.endswith(("query_embed.weight", "seq_pos_embed", "pos_emb", "action_tokens")):
        return (1.0 if "query_embed" in key else 0.1) * normal
    return scale(key) * normal * shape[-1] ** -0.5  # linear layers: 1 / sqrt(fan-in)


def random_state(layout: dict[str, tuple[int, ...]], seed: int = SEED) -> dict[str, Tensor]:
    """A state dict of ``layout`` (key -> shape), every tensor :func:`random_value`."""
    return {k: random_value(k, tuple(s), seed) for k, s in layout.items()}


def random_frames(frames: int, size: int, seed: int = SEED) -> Tensor:
    """(frames, 3, size, size) ImageNet-normalised frames: smooth seeded colours, some noise."""
    g = torch.Generator().manual_seed(seed)
    low = torch.rand(frames, 3, LOW_RES, LOW_RES, generator=g)
    pixels = F.interpolate(low, size=(size, size), mode="bilinear", align_corners=False)
    pixels = (pixels + 0.05 * torch.rand(frames, 3, size, size, generator=g)).clamp(0, 1)
    return (pixels - MEAN[:, None, None]) / STD[:, None, None]
