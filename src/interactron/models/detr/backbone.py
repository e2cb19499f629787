"""Backbones: a small conv net for the CPU preset, and ResNet-50 (optionally DC5) for the paper.

The ResNet-50 is written here with torchvision's parameter names and frozen batch norm, as in
DETR, so public DETR-R50 / DC5 checkpoints load without torchvision.
"""

from __future__ import annotations

import itertools

import torch
from torch import Tensor, nn


class FrozenBatchNorm2d(nn.Module):
    """Batch norm with fixed statistics and affine parameters (buffers, as in DETR)."""

    def __init__(self, n: int) -> None:
        super().__init__()
        for name, init in (("weight", torch.ones), ("bias", torch.zeros),
                           ("running_mean", torch.zeros), ("running_var", torch.ones)):
            self.register_buffer(name, init(n))

    def forward(self, x: Tensor) -> Tensor:
        scale = self.weight * (self.running_var + 1e-5).rsqrt()
        shift = self.bias - self.running_mean * scale
        return x * scale[None, :, None, None] + shift[None, :, None, None]


class Bottleneck(nn.Module):
    expansion = 4

    def __init__(self, cin: int, width: int, stride: int, dilation: int, downsample: bool
                 ) -> None:
        super().__init__()
        cout = width * self.expansion
        self.conv1 = nn.Conv2d(cin, width, 1, bias=False)
        self.bn1 = FrozenBatchNorm2d(width)
        self.conv2 = nn.Conv2d(width, width, 3, stride, padding=dilation, dilation=dilation,
                               bias=False)
        self.bn2 = FrozenBatchNorm2d(width)
        self.conv3 = nn.Conv2d(width, cout, 1, bias=False)
        self.bn3 = FrozenBatchNorm2d(cout)
        self.relu = nn.ReLU(inplace=True)
        self.downsample = (nn.Sequential(nn.Conv2d(cin, cout, 1, stride, bias=False),
                                         FrozenBatchNorm2d(cout)) if downsample else None)

    def forward(self, x: Tensor) -> Tensor:
        out = self.relu(self.bn1(self.conv1(x)))
        out = self.relu(self.bn2(self.conv2(out)))
        out = self.bn3(self.conv3(out))
        return self.relu(out + (self.downsample(x) if self.downsample is not None else x))


class ResNet50Body(nn.Module):
    """ResNet-50 up to layer4 (stride 32, or 16 with ``dilation`` = DC5).

    DC5 as torchvision's ``replace_stride_with_dilation=[False, False, True]`` (which DETR
    uses): layer4's first block drops its stride and keeps dilation 1, its later blocks
    dilate by 2.
    """

    def __init__(self, dilation: bool) -> None:
        super().__init__()
        self.conv1 = nn.Conv2d(3, 64, 7, 2, 3, bias=False)
        self.bn1 = FrozenBatchNorm2d(64)
        self.relu = nn.ReLU(inplace=True)
        self.maxpool = nn.MaxPool2d(3, 2, 1)
        cin = 64
        for i, (width, blocks, stride) in enumerate(((64, 3, 1), (128, 4, 2), (256, 6, 2),
                                                    (512, 3, 2)), start=1):
            dil = 1
            if i == 4 and dilation:
                stride, dil = 1, 2
            layer = [Bottleneck(cin, width, stride, 1, True)]
            cin = width * 4
            layer += [Bottleneck(cin, width, 1, dil, False) for _ in range(blocks - 1)]
            setattr(self, f"layer{i}", nn.Sequential(*layer))
        self.out_channels = cin

    def forward(self, x: Tensor) -> Tensor:
        x = self.maxpool(self.relu(self.bn1(self.conv1(x))))
        return self.layer4(self.layer3(self.layer2(self.layer1(x))))


class ResNet50(nn.Module):
    """Wrapper giving DETR's ``backbone.0.body.*`` layout after the name mapping."""

    def __init__(self, dilation: bool) -> None:
        super().__init__()
        self.body = ResNet50Body(dilation)
        self.out_channels = self.body.out_channels
        self.stride = 16 if dilation else 32

    def forward(self, x: Tensor) -> Tensor:
        return self.body(x)


class SmallBackbone(nn.Module):
    """A residual conv net: a stride-2 stem, then one stride-2 stage per entry of ``channels``."""

    def __init__(self, channels: list[int]) -> None:
        super().__init__()
        self.stem = nn.Sequential(nn.Conv2d(3, channels[0], 3, 2, 1, bias=False),
                                  nn.BatchNorm2d(channels[0]), nn.ReLU(inplace=True))
        stages = []
        for cin, cout in itertools.pairwise(channels):
            stages.append(_SmallStage(cin, cout))
        self.stages = nn.Sequential(*stages)
        self.out_channels = channels[-1]
        self.stride = 2 ** len(channels)

    def forward(self, x: Tensor) -> Tensor:
        return self.stages(self.stem(x))


class _SmallStage(nn.Module):
    def __init__(self, cin: int, cout: int) -> None:
        super().__init__()
        self.down = nn.Sequential(nn.Conv2d(cin, cout, 3, 2, 1, bias=False),
                                  nn.BatchNorm2d(cout), nn.ReLU(inplace=True))
        self.block = nn.Sequential(nn.Conv2d(cout, cout, 3, 1, 1, bias=False),
                                   nn.BatchNorm2d(cout), nn.ReLU(inplace=True),
                                   nn.Conv2d(cout, cout, 3, 1, 1, bias=False),
                                   nn.BatchNorm2d(cout))

    def forward(self, x: Tensor) -> Tensor:
        x = self.down(x)
        return torch.relu(x + self.block(x))
