"""Feature adjustment sampling on the search branch (paper Sec. III-B): adjusted search -> F'_h (C x 16 x 16).

A plain 2x2 conv (22->21), a 4x4 conv (->18), two 3x3 convs (->14) and a 3x3 deconvolution (->16).
"""
from __future__ import annotations

import torch
from torch import nn

from tracker.model.blocks import ConvBNReLU


class FeatureAdjustmentSampling(nn.Module):
    """Convolutions of several receptive fields bringing the adjusted search features to the 16x16 window grid."""

    def __init__(self, dim: int, out_dim: int) -> None:
        super().__init__()
        self.reduce = nn.Conv2d(dim, dim, 2)  # no norm / activation, as in the official model
        self.conv1 = ConvBNReLU(dim, out_dim, 4)
        self.conv2 = ConvBNReLU(out_dim, out_dim, 3)
        self.conv3 = ConvBNReLU(out_dim, out_dim, 3)
        self.deconv = ConvBNReLU(out_dim, out_dim, 3, transposed=True)

    def forward(self, search_adjusted: torch.Tensor) -> torch.Tensor:
        return self.deconv(self.conv3(self.conv2(self.conv1(self.reduce(search_adjusted)))))
