"""NanoTrack v2 in torch (backbone, depthwise BAN head), loaded from `nanotrackv2.pth`: the teacher that SGDViT
learns from. Its raw outputs match the ONNX pair that OpenCV's TrackerNano runs (tests check it on the same
crops); `decode` turns them into per-cell scores and boxes in search-crop pixels (docs/training.md § Teacher).
"""
from __future__ import annotations

from pathlib import Path

import torch
import torch.nn.functional as F
from torch import nn

from tracker.model.mobile_backbone import MobileNetV3Features, read_nanotrack_state
from tracker.types import TrackerError, raise_key_problems, state_problems

TEACHER_TEMPLATE_PX = 127
TEACHER_SEARCH_PX = 255
TEACHER_STRIDE_PX = 16
TEACHER_OUTPUT_CELLS = 16
FEATURE_CHANNELS = 48  # the backbone's stride-16 map
CORR_CHANNELS = 64  # one channel per template cell (8 x 8)
TOWER_CHANNELS = 96
TOWER_BLOCKS = 6
# NanoTrack's own tracking step (configv2.yaml TRACK)
TEACHER_PENALTY_K = 0.150
TEACHER_WINDOW_INFLUENCE = 0.490
TEACHER_LR = 0.385


class ChannelAttention(nn.Module):
    """Global average pool -> 1x1 conv -> ReLU -> 1x1 conv -> sigmoid, a per-channel gate (`CA_layer`)."""

    def __init__(self, channels: int) -> None:
        super().__init__()
        self.fc1 = nn.Conv2d(channels, channels, 1)
        self.fc2 = nn.Conv2d(channels, channels, 1)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        gate = torch.sigmoid(self.fc2(F.relu(self.fc1(F.adaptive_avg_pool2d(x, 1)))))
        return x * gate


class PixelwiseCorrelation(nn.Module):
    """1x1 conv + BN on both maps, then every search cell's dot product with every template cell (64 channels
    for an 8x8 template), gated by channel attention (`corr_pw_*`)."""

    def __init__(self, channels: int, corr_channels: int) -> None:
        super().__init__()
        self.conv_kernel = nn.Sequential(nn.Conv2d(channels, channels, 1), nn.BatchNorm2d(channels))
        self.conv_search = nn.Sequential(nn.Conv2d(channels, channels, 1), nn.BatchNorm2d(channels))
        self.CA_layer = ChannelAttention(corr_channels)

    def forward(self, z: torch.Tensor, x: torch.Tensor) -> torch.Tensor:
        k = self.conv_kernel(z).flatten(2)  # [B, C, Nz]
        s = self.conv_search(x)
        b, _, h, w = s.shape
        corr = torch.bmm(k.transpose(1, 2), s.flatten(2)).reshape(b, k.shape[-1], h, w)
        return self.CA_layer(corr)


def _tower(c_in: int, width: int, blocks: int) -> nn.Sequential:
    layers: list[nn.Module] = []
    for i in range(blocks):
        c = c_in if i == 0 else width
        layers += [nn.Conv2d(c, c, 3, padding=1, groups=c, bias=False), nn.Conv2d(c, width, 1, bias=False),
                   nn.BatchNorm2d(width), nn.ReLU6()]
    return nn.Sequential(*layers)


class DepthwiseBAN(nn.Module):
    """The head: correlation -> 6 depthwise-separable blocks -> 2 logits (bg, fg) / exp(4 distances)."""

    def __init__(self) -> None:
        super().__init__()
        self.corr_pw_cls = PixelwiseCorrelation(FEATURE_CHANNELS, CORR_CHANNELS)
        self.corr_pw_reg = PixelwiseCorrelation(FEATURE_CHANNELS, CORR_CHANNELS)
        self.cls_pw_tower = _tower(CORR_CHANNELS, TOWER_CHANNELS, TOWER_BLOCKS)
        self.bbox_pw_tower = _tower(CORR_CHANNELS, TOWER_CHANNELS, TOWER_BLOCKS)
        self.cls_pred = nn.Sequential(nn.Conv2d(TOWER_CHANNELS, 2, 1))
        self.bbox_pred = nn.Sequential(nn.Conv2d(TOWER_CHANNELS, 4, 1))

    def forward(self, zf: torch.Tensor, xf: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        cls = self.cls_pred(self.cls_pw_tower(self.corr_pw_cls(zf, xf)))
        loc = torch.exp(self.bbox_pred(self.bbox_pw_tower(self.corr_pw_reg(zf, xf))))
        return cls, loc


class NanoTrackV2(nn.Module):
    """NanoTrack v2: raw BGR 0..255 crops (template 127, search 255) -> cls [B,2,16,16], loc [B,4,16,16]."""

    def __init__(self) -> None:
        super().__init__()
        self.backbone = MobileNetV3Features()
        self.ban_head = DepthwiseBAN()

    def features(self, x: torch.Tensor) -> torch.Tensor:
        return self.backbone(x)[1]

    def forward(self, z: torch.Tensor, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        return self.ban_head(self.features(z), self.features(x))


def load_teacher(path: str | Path) -> NanoTrackV2:
    """NanoTrack v2 from its checkpoint (`nanotrackv2.pth`), every backbone and head tensor, in eval mode with
    gradients off. The unused neck (`neck.*`) is skipped; anything else missing or extra is a TrackerError."""
    state = read_nanotrack_state(path)
    state = {k: v for k, v in state.items() if not k.startswith("neck.")}
    model = NanoTrackV2()
    raise_key_problems(f"NanoTrack checkpoint {path}", state_problems(state, model.state_dict(), source="NanoTrack"))
    model.load_state_dict(state, strict=True)
    model.eval()
    for p in model.parameters():
        p.requires_grad_(False)
    return model


def cell_offsets_px(n: int = TEACHER_OUTPUT_CELLS, stride: int = TEACHER_STRIDE_PX) -> torch.Tensor:
    """Each output cell's position relative to the search-crop centre, in crop pixels (NanoTrack's points)."""
    return -(n // 2) * stride + stride * torch.arange(n, dtype=torch.float32)


def decode(cls: torch.Tensor, loc: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """(p_fg [B, N*N], boxes [B, N*N, 4] as x1, y1, x2, y2 in search-crop pixels from the crop's top-left)."""
    if cls.dim() != 4 or cls.shape[1] != 2 or loc.shape[1] != 4:
        raise TrackerError(f"teacher outputs must be cls [B,2,N,N] and loc [B,4,N,N]; got {tuple(cls.shape)}, "
                           f"{tuple(loc.shape)}")
    b, _, n, _ = cls.shape
    p_fg = F.softmax(cls.float(), dim=1)[:, 1].reshape(b, -1)
    off = cell_offsets_px(n).to(loc.device) + TEACHER_SEARCH_PX // 2
    gy, gx = torch.meshgrid(off, off, indexing="ij")
    d = loc.float().reshape(b, 4, -1)
    gx, gy = gx.reshape(1, -1), gy.reshape(1, -1)
    boxes = torch.stack([gx - d[:, 0], gy - d[:, 1], gx + d[:, 2], gy + d[:, 3]], dim=-1)
    return p_fg, boxes
