"""Feature extraction for the `mobile` variant: NanoTrack v2's pretrained MobileNetV3-small, plus an adapter
that gives SGDViT's blocks the feature geometry they were designed for.
More in docs/module_notes.md (tracker.model.mobile_backbone).
"""
from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path
from typing import Any

import torch
import torch.nn.functional as F
from torch import nn

from tracker.types import TrackerError, raise_key_problems, state_problems

# (kernel, expanded width, output width, squeeze-excite, hard-swish, stride) of features.1 .. features.8
MOBILENET_V3_SMALL_SPEC: tuple[tuple[int, int, int, bool, bool, int], ...] = (
    (3, 16, 16, True, False, 2),
    (3, 72, 24, False, False, 2),
    (3, 88, 24, False, False, 1),
    (5, 96, 40, True, True, 2),
    (5, 240, 40, True, True, 1),
    (5, 240, 40, True, True, 1),
    (5, 120, 48, True, True, 1),
    (5, 144, 48, True, True, 1),
)
STEM_CHANNELS = 16
LOW_CHANNELS = 24  # stride-8 output of features.3
HIGH_CHANNELS = 48  # stride-16 output of features.8 (NanoTrack's feature map)
LOW_INDEX = 3  # features index whose output is the stride-8 map
STAGE_WIDTHS = (STEM_CHANNELS, LOW_CHANNELS, 40, HIGH_CHANNELS)  # what config.backbone_channels[:4] must say
# backbone "layers" for freezing / unfreezing (same numbering role as BN-AlexNet's layer1..5)
LAYER_GROUPS: dict[int, tuple[int, ...]] = {1: (0, 1), 2: (2, 3), 3: (4, 5, 6), 4: (7,), 5: (8,)}
TEMPLATE_CELLS = 6
SEARCH_CELLS = 26
CROP_START = 5  # first kept stride-8 cell (template 16 -> 5..10, search 36 -> 5..30)


def _make_divisible(v: float, divisor: int = 8) -> int:
    new_v = max(divisor, int(v + divisor / 2) // divisor * divisor)
    return new_v + divisor if new_v < 0.9 * v else new_v


class SqueezeExcite(nn.Module):
    """Global average pool -> Linear -> ReLU -> Linear -> hard-sigmoid, a per-channel gate."""

    def __init__(self, channels: int) -> None:
        super().__init__()
        hidden = _make_divisible(channels // 4)
        self.fc = nn.Sequential(nn.Linear(channels, hidden), nn.ReLU(inplace=True), nn.Linear(hidden, channels),
                                nn.Hardsigmoid())

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        b, c = x.shape[0], x.shape[1]
        gate = self.fc(x.mean(dim=(2, 3)).reshape(b, c))
        return x * gate.reshape(b, c, 1, 1).to(x.dtype)


class InvertedResidual(nn.Module):
    """MobileNetV3 block; `conv` indices match NanoTrack's checkpoint (BatchNorm after every conv)."""

    def __init__(self, c_in: int, kernel: int, hidden: int, c_out: int, se: bool, hswish: bool,
                 stride: int) -> None:
        super().__init__()
        self.residual = stride == 1 and c_in == c_out
        act: type[nn.Module] = nn.Hardswish if hswish else nn.ReLU
        pad = (kernel - 1) // 2
        dw = nn.Conv2d(hidden, hidden, kernel, stride, pad, groups=hidden, bias=False)
        if c_in == hidden:  # no expansion: dw, BN, act, SE, project, BN
            layers = [dw, nn.BatchNorm2d(hidden), act(), SqueezeExcite(hidden) if se else nn.Identity(),
                      nn.Conv2d(hidden, c_out, 1, bias=False), nn.BatchNorm2d(c_out)]
        else:  # expand, BN, act, dw, BN, SE, act, project, BN
            layers = [nn.Conv2d(c_in, hidden, 1, bias=False), nn.BatchNorm2d(hidden), act(),
                      dw, nn.BatchNorm2d(hidden), SqueezeExcite(hidden) if se else nn.Identity(), act(),
                      nn.Conv2d(hidden, c_out, 1, bias=False), nn.BatchNorm2d(c_out)]
        self.conv = nn.Sequential(*layers)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        y = self.conv(x)
        return x + y if self.residual else y


class MobileNetV3Features(nn.Module):
    """NanoTrack v2's backbone: [B,3,H,W] raw BGR -> (stride-8 map [B,24,..], stride-16 map [B,48,..])."""

    def __init__(self) -> None:
        super().__init__()
        blocks: list[nn.Module] = [nn.Sequential(nn.Conv2d(3, STEM_CHANNELS, 3, 2, 1, bias=False),
                                                 nn.BatchNorm2d(STEM_CHANNELS), nn.Hardswish())]
        c_in = STEM_CHANNELS
        for kernel, hidden, c_out, se, hs, stride in MOBILENET_V3_SMALL_SPEC:
            blocks.append(InvertedResidual(c_in, kernel, hidden, c_out, se, hs, stride))
            c_in = c_out
        self.features = nn.Sequential(*blocks)

    def forward(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        low = x
        for i, block in enumerate(self.features):
            x = block(x)
            if i == LOW_INDEX:
                low = x
        return low, x


class FeatureAdapter(nn.Module):
    """(stride-8, stride-16) maps -> [B, out, 6, 6] (template) or [B, out, 26, 26] (search), stride 8."""

    def __init__(self, out_channels: int) -> None:
        super().__init__()
        self.conv = nn.Conv2d(LOW_CHANNELS + HIGH_CHANNELS, out_channels, 3)
        self.bn = nn.BatchNorm2d(out_channels)

    def forward(self, low: torch.Tensor, high: torch.Tensor) -> torch.Tensor:
        side = low.shape[-1]
        cells = TEMPLATE_CELLS if side <= 2 * CROP_START + TEMPLATE_CELLS else SEARCH_CELLS
        up = F.interpolate(high, size=tuple(low.shape[-2:]), mode="bilinear", align_corners=False)
        x = torch.cat([low, up.to(low.dtype)], dim=1)
        # the 3x3 valid conv needs one cell of margin around the kept window
        a, b = CROP_START - 1, CROP_START + cells + 1
        return self.bn(self.conv(x[:, :, a:b, a:b]))


class MobileBackbone(nn.Module):
    """Pretrained MobileNetV3-small (`features`) + trained adapter; the SGDViT backbone interface."""

    FEATURE_OFFSET_PX = 8.0 * CROP_START  # output cell k sits at crop pixel 40 + 8k (padded stride-8 grid)
    FEATURE_STRIDE_PX = 8.0

    def __init__(self, out_channels: int) -> None:
        super().__init__()
        self.body = MobileNetV3Features()
        self.adapter = FeatureAdapter(out_channels)

    @property
    def stem_weight(self) -> torch.Tensor:
        return self.body.features[0][0].weight

    def layers(self) -> dict[int, nn.Module]:
        """Freezing groups 1..5 (stem .. last block). The adapter is not a backbone layer: it always trains."""
        feats = self.body.features
        return {k: nn.ModuleList([feats[i] for i in idx]) for k, idx in LAYER_GROUPS.items()}

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        low, high = self.body(x)
        return self.adapter(low, high)


# -- NanoTrack v2 checkpoint ------------------------------------------------------------------------------------
NANOTRACK_PREFIX = "backbone."  # NanoTrack's key prefix for the backbone; neck / ban_head are not used
OURS_PREFIX = "backbone.body."  # where the same modules sit inside SGDViT


def nanotrack_key_table(model: nn.Module) -> dict[str, str]:
    """NanoTrack key -> our SGDViT key, for every backbone parameter and buffer (one-to-one)."""
    ours = [k for k in model.state_dict() if k.startswith(OURS_PREFIX)]
    return {NANOTRACK_PREFIX + k[len(OURS_PREFIX):]: k for k in ours}


def read_nanotrack_state(path: str | Path) -> dict[str, torch.Tensor]:
    """The state dict inside `nanotrackv2.pth` (a pysot {epoch, state_dict, optimizer} pickle), safely loaded."""
    path = Path(path)
    if not path.is_file():
        raise TrackerError(f"NanoTrack checkpoint not found: {path} (expected nanotrackv2.pth)")
    import numpy as np

    # the file pickles a numpy scalar (the epoch's dtype): allow exactly those globals, nothing else
    allowed: list[Any] = [(np._core.multiarray.scalar, "numpy.core.multiarray.scalar"), np.dtype]
    allowed += [type(np.dtype(t)) for t in ("float64", "float32", "int64", "int32")]
    try:
        with torch.serialization.safe_globals(allowed):
            blob = torch.load(str(path), map_location="cpu", weights_only=True)
    except Exception as exc:  # a corrupt file or an unexpected pickle
        raise TrackerError(f"{path}: cannot read the NanoTrack checkpoint: {exc}") from exc
    state = blob.get("state_dict", blob) if isinstance(blob, dict) else None
    if not isinstance(state, Mapping):
        raise TrackerError(f"{path}: expected a dict with a 'state_dict' entry; received {type(blob).__name__}")
    return {k.removeprefix("module."): v for k, v in state.items() if isinstance(v, torch.Tensor)}


def load_nanotrack_backbone(model: nn.Module, source: str | Path | Mapping[str, torch.Tensor]) -> int:
    """Copy NanoTrack v2's backbone weights into `model` (an SGDViT of the mobile variant), strictly.

    Every NanoTrack `backbone.*` key must map to one of ours with the same shape and every one of ours must be
    covered; otherwise `TrackerError` lists the problems. Returns the number of tensors copied.
    """
    state = read_nanotrack_state(source) if isinstance(source, (str, Path)) else dict(source)
    table = nanotrack_key_table(model)
    if not table:
        raise TrackerError("load_nanotrack_backbone: the model has no MobileNetV3 backbone "
                           "(build it with build_sgdvit('mobile'))")
    ours = model.state_dict()
    theirs = {k: v for k, v in state.items() if k.startswith(NANOTRACK_PREFIX)}
    # compare in NanoTrack's key names: each of our backbone tensors under the key it maps from
    expected = {key: ours[target] for key, target in table.items()}
    raise_key_problems("NanoTrack backbone does not match the mobile variant's",
                       state_problems(theirs, expected, source="NanoTrack"))
    with torch.no_grad():
        for key, target in table.items():
            ours[target].copy_(theirs[key].to(ours[target].dtype))
    return len(table)
