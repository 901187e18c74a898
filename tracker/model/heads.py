"""Classification and regression network: two GroupNorm conv towers on the 14x14 token map -> 11x11 maps.

loc (4 channels: left, right, top, bottom as tanh(d/143)), cls1 (2: background, foreground), cls2 (1 logit).
"""
from __future__ import annotations

import torch
from torch import nn

from tracker.model.blocks import ConvGNReLU


class ConvTower(nn.Module):
    """4x4 conv-GN-ReLU (14 -> 11), then `depth` x [3x3 conv (pad 1)-GN-ReLU]."""

    def __init__(self, c_in: int, channels: int, depth: int, groups: int) -> None:
        super().__init__()
        blocks = [ConvGNReLU(c_in, channels, 4, padding=0, groups=groups)]
        blocks += [ConvGNReLU(channels, channels, 3, padding=1, groups=groups) for _ in range(depth)]
        self.blocks = nn.Sequential(*blocks)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.blocks(x)


class ClassificationRegressionHeads(nn.Module):
    """loc tower + 3x3 conv -> loc [B,4,11,11]; cls tower + two 3x3 convs -> cls1 [B,2,..], cls2 [B,1,..]."""

    def __init__(self, c_in: int, channels: int, depth: int, groups: int) -> None:
        super().__init__()
        self.loc_tower = ConvTower(c_in, channels, depth, groups)
        self.loc_out = nn.Conv2d(channels, 4, 3, padding=1)
        self.cls_tower = ConvTower(c_in, channels, depth, groups)
        self.cls1 = nn.Conv2d(channels, 2, 3, padding=1)
        self.cls2 = nn.Conv2d(channels, 1, 3, padding=1)

    def forward(self, x: torch.Tensor) -> dict[str, torch.Tensor]:
        cls = self.cls_tower(x)
        return {"loc": self.loc_out(self.loc_tower(x)), "cls1": self.cls1(cls), "cls2": self.cls2(cls)}
