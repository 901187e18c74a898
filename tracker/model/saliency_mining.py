"""Object saliency mining network (paper Sec. III-A): similarity map, spatial and channel fusion, F_l and M.

S1 = depthwise xcorr of the adjusted search and template features; S2 = Deconv(Conv(MLP(S1)));
two 1x1 branches give the saliency features F_l (C x 16 x 16) and the saliency map M (1 x 16 x 16).
"""
from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn

from tracker.model.blocks import ConvBNReLU


def depthwise_xcorr(search: torch.Tensor, kernel: torch.Tensor) -> torch.Tensor:
    """Per-channel cross-correlation: search [B,C,H,W] with kernel [B or 1,C,kh,kw] -> [B,C,H-kh+1,W-kw+1].

    One grouped convolution over the batch folded into channels (groups = B*C): a single oneDNN call,
    differentiable in both inputs, and an ONNX Conv with a non-constant weight.
    """
    b, c, h, w = search.shape
    kh, kw = int(kernel.shape[-2]), int(kernel.shape[-1])
    if kernel.shape[0] != b:
        kernel = kernel.expand(b, -1, -1, -1)
    weight = kernel.to(search.dtype).reshape(b * c, 1, kh, kw)
    out = F.conv2d(search.reshape(1, b * c, h, w), weight, groups=b * c)
    return out.reshape(b, c, h - kh + 1, w - kw + 1)


class SpatialFusionMLP(nn.Module):
    """The "spatial-wise fusion" MLP: Linear-GELU-Linear on the channel vector at every position (no residual)."""

    def __init__(self, dim: int, hidden: int) -> None:
        super().__init__()
        self.fc1 = nn.Linear(dim, hidden)
        self.act = nn.GELU()
        self.fc2 = nn.Linear(hidden, dim)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        b, c, h, w = x.shape
        # 2-D [positions, channels] rows: a plain GEMM (a 4-D strided input would make F.linear broadcast the
        # weight into a batched matmul, copying it per call)
        tokens = x.permute(0, 2, 3, 1).reshape(b * h * w, c)
        tokens = self.fc2(self.act(self.fc1(tokens)))
        return tokens.reshape(b, h, w, c).permute(0, 3, 1, 2)


class ChannelFusion(nn.Module):
    """The conv-deconv "channel-wise fusion": 4x4 conv (21->18), two 3x3 convs (->14), 3x3 deconv (->16)."""

    def __init__(self, dim: int, out_dim: int) -> None:
        super().__init__()
        self.conv1 = ConvBNReLU(dim, out_dim, 4)
        self.conv2 = ConvBNReLU(out_dim, out_dim, 3)
        self.conv3 = ConvBNReLU(out_dim, out_dim, 3)
        self.deconv = ConvBNReLU(out_dim, out_dim, 3, transposed=True)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.deconv(self.conv3(self.conv2(self.conv1(x))))


class ObjectSaliencyMining(nn.Module):
    """Adjust convs (shared by both branches), correlation, fusion, and the F_l / M branches."""

    def __init__(self, in_dim: int, dim: int, mlp_ratio: int, out_dim: int) -> None:
        super().__init__()
        self.adjust1 = ConvBNReLU(in_dim, dim, 3)
        self.adjust2 = ConvBNReLU(dim, dim, 3)
        self.spatial_fusion = SpatialFusionMLP(dim, dim * mlp_ratio)
        self.channel_fusion = ChannelFusion(dim, out_dim)
        self.saliency_map_head = ConvBNReLU(out_dim, 1, 1)
        self.saliency_feature_head = ConvBNReLU(out_dim, out_dim, 1)

    def adjust(self, features: torch.Tensor) -> torch.Tensor:
        """Backbone features -> adjusted features (search 26->22, template 6->2, the correlation kernel)."""
        return self.adjust2(self.adjust1(features))

    def forward(self, search_adjusted: torch.Tensor, template_kernel: torch.Tensor
                ) -> tuple[torch.Tensor, torch.Tensor]:
        """Return (F_l [B,C,16,16], M [B,1,16,16])."""
        similarity = depthwise_xcorr(search_adjusted, template_kernel)
        fused = self.channel_fusion(self.spatial_fusion(similarity))
        # M decides the window order through an argmax: its 1x1 projection runs at the head's own weight
        # precision (fp32 unless the whole model was cast), also under autocast
        with torch.autocast(fused.device.type, enabled=False):
            saliency = self.saliency_map_head(fused.to(self.saliency_map_head.conv.weight.dtype))
        return self.saliency_feature_head(fused), saliency
