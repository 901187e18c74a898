"""Feature extraction: the BN-AlexNet backbone shared by the template and search branches.

Five conv blocks (96/256/384/384/256 channels in the reference), no padding; only layer5's output is used.
"""
from __future__ import annotations

import torch
from torch import nn


class ConvBN(nn.Module):
    """conv (bias, no padding) + BatchNorm, optionally followed by max-pool and/or ReLU."""

    def __init__(self, c_in: int, c_out: int, kernel: int, stride: int = 1, pool: bool = False,
                 relu: bool = True) -> None:
        super().__init__()
        self.conv = nn.Conv2d(c_in, c_out, kernel, stride=stride)
        self.bn = nn.BatchNorm2d(c_out)
        self.pool = nn.MaxPool2d(3, stride=2) if pool else nn.Identity()
        self.act = nn.ReLU(inplace=True) if relu else nn.Identity()

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.act(self.pool(self.bn(self.conv(x))))


class AlexNetBackbone(nn.Module):
    """BN-AlexNet: template 3x127x127 -> C5x6x6, search 3x287x287 -> C5x26x26 (C5 = 256 in the reference)."""

    FEATURE_OFFSET_PX = 43.0  # output cell k's receptive-field centre is at crop pixel 43 + 8k
    FEATURE_STRIDE_PX = 8.0

    def __init__(self, channels: tuple[int, int, int, int, int]) -> None:
        super().__init__()
        c1, c2, c3, c4, c5 = channels
        self.layer1 = ConvBN(3, c1, 11, stride=2, pool=True)
        self.layer2 = ConvBN(c1, c2, 5, pool=True)
        self.layer3 = ConvBN(c2, c3, 3)
        self.layer4 = ConvBN(c3, c4, 3)
        self.layer5 = ConvBN(c4, c5, 3, relu=False)

    @property
    def stem_weight(self) -> torch.Tensor:
        """The first conv's weight: its dtype and device are the model's."""
        return self.layer1.conv.weight

    def layers(self) -> dict[int, ConvBN]:
        return {1: self.layer1, 2: self.layer2, 3: self.layer3, 4: self.layer4, 5: self.layer5}

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.layer5(self.layer4(self.layer3(self.layer2(self.layer1(x)))))
