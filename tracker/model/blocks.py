"""Small building blocks shared by the SGDViT head modules: conv/deconv + norm + ReLU units.

Kept apart so each paper block (saliency mining, adjustment sampling, heads) reads as a list of its layers.
"""
from __future__ import annotations

import torch
from torch import nn


class ConvBNReLU(nn.Module):
    """conv (no padding, bias) + BatchNorm2d + ReLU; `transposed` makes it a stride-1 deconvolution."""

    def __init__(self, c_in: int, c_out: int, kernel: int, stride: int = 1, transposed: bool = False) -> None:
        super().__init__()
        conv_cls = nn.ConvTranspose2d if transposed else nn.Conv2d
        self.conv = conv_cls(c_in, c_out, kernel, stride=stride)
        self.bn = nn.BatchNorm2d(c_out)
        self.act = nn.ReLU(inplace=True)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.act(self.bn(self.conv(x)))


class ConvGNReLU(nn.Module):
    """conv (bias) + GroupNorm + ReLU, the unit of the classification / regression towers."""

    def __init__(self, c_in: int, c_out: int, kernel: int, padding: int, groups: int) -> None:
        super().__init__()
        self.conv = nn.Conv2d(c_in, c_out, kernel, padding=padding)
        self.norm = nn.GroupNorm(groups, c_out)
        self.act = nn.ReLU(inplace=True)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.act(self.norm(self.conv(x)))
