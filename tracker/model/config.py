"""The SGDViT model configuration: one frozen dataclass, three presets ("reference", "mobile" and "tiny").

Strict: unknown keys, wrong types and out-of-range values raise `ModelConfigError` naming key, value and range.
"""
from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Any

from tracker.checks import check_choice, check_number
from tracker.types import TrackerError

MOBILE_STAGE_WIDTHS = (16, 24, 40, 48)  # MobileNetV3-small stem, stride 8, stride 16 (40), NanoTrack output

WINDOW_MODES = ("reference", "paper")
VARIANTS = ("reference", "mobile", "tiny")
BACKBONES = ("alexnet", "mobilenetv3")
DECODER_RESIDUALS = ("tokens", "encoder")
FINE_WINDOW_CHOICES = (0, 3, 11, 16)  # 16 windows; (16 - n) + 4n patches must be a square


class ModelConfigError(TrackerError, ValueError):
    """A model configuration key is unknown, or its value has the wrong type or is out of range."""


@dataclass(frozen=True)
class SGDViTConfig:
    """Hyper-parameters of the SGDViT network (defaults = the official model)."""

    variant: str = "reference"  # preset name this config came from ("reference" | "mobile" | "tiny"); in checkpoints
    # "alexnet": BN-AlexNet (the paper's); "mobilenetv3": NanoTrack v2's pretrained MobileNetV3-small + adapter
    backbone: str = "alexnet"
    template_size_px: int = 127  # template crop side; the token layout is fixed for 127 / 287
    search_size_px: int = 287  # search crop side
    # BN-AlexNet layer1..5 widths; for "mobilenetv3" the fixed stage widths (16, 24, 40, 48) then the adapter's
    backbone_channels: tuple[int, int, int, int, int] = (96, 256, 384, 384, 256)
    mining_dim: int = 384  # width of the shared adjust convs, the correlation and the spatial-fusion MLP
    mlp_ratio: int = 4  # spatial-fusion MLP hidden width = mining_dim * mlp_ratio
    embed_dim: int = 256  # channel-fusion output, token and Transformer width (= backbone_channels[-1])
    num_heads: int = 8  # attention heads of the (shared) multi-head attention
    ffn_dim: int = 1024  # Transformer feed-forward hidden width
    head_channels: int = 256  # width of the classification / regression towers
    head_groups: int = 32  # GroupNorm groups in the towers
    head_depth: int = 5  # number of 3x3 conv-GN-ReLU blocks after the first 4x4 block in each tower
    window_cells: int = 4  # saliency-adaption window side, in 16x16 feature cells
    num_fine_windows: int = 11  # windows kept fine (cut into 2x2 patches); the rest are coarsened
    window_mode: str = "reference"  # "reference": least salient windows fine (official weights); "paper": most salient fine
    # "tokens": the decoder's residual is the input tokens (official code and weights); "encoder": the encoder
    # output M4, as the paper's Eq. 6 has it
    decoder_residual: str = "tokens"
    gumbel_tau: float = 1.0  # Gumbel-Softmax temperature (training only; eval uses the noise-free argmax)
    pos_table_size: int = 50  # rows of the learned row / column position tables
    dropout: float = 0.1  # Transformer residual / FFN dropout (training only)
    attn_dropout: float = 0.1  # attention-probability dropout (training only)

    def __post_init__(self) -> None:
        check_choice("variant", self.variant, VARIANTS, ModelConfigError)
        check_choice("window_mode", self.window_mode, WINDOW_MODES, ModelConfigError)
        check_choice("backbone", self.backbone, BACKBONES, ModelConfigError)
        check_choice("decoder_residual", self.decoder_residual, DECODER_RESIDUALS, ModelConfigError)
        _check_int("template_size_px", self.template_size_px, 127, 127)
        _check_int("search_size_px", self.search_size_px, 287, 287)
        if len(self.backbone_channels) != 5:
            raise ModelConfigError(
                f"backbone_channels={self.backbone_channels!r}: need exactly 5 widths (layer1..layer5)"
            )
        for i, c in enumerate(self.backbone_channels):
            _check_int(f"backbone_channels[{i}]", c, 1, 4096)
        if self.backbone == "mobilenetv3" and tuple(self.backbone_channels[:4]) != MOBILE_STAGE_WIDTHS:
            raise ModelConfigError(
                f"backbone_channels={list(self.backbone_channels)}: the mobilenetv3 backbone's stage widths are "
                f"fixed at {list(MOBILE_STAGE_WIDTHS)}; only the last entry (the adapter's width) may change")
        for key in ("mining_dim", "embed_dim", "ffn_dim", "head_channels"):
            _check_int(key, getattr(self, key), 1, 8192)
        _check_int("mlp_ratio", self.mlp_ratio, 1, 16)
        _check_int("num_heads", self.num_heads, 1, 64)
        _check_int("head_groups", self.head_groups, 1, 1024)
        _check_int("head_depth", self.head_depth, 0, 16)
        _check_int("window_cells", self.window_cells, 4, 4)
        # the patches must tile a square token map
        check_choice("num_fine_windows", self.num_fine_windows, FINE_WINDOW_CHOICES, ModelConfigError)
        _check_int("pos_table_size", self.pos_table_size, 16, 1024)
        check_number("gumbel_tau", self.gumbel_tau, 1e-3, 100.0, ModelConfigError)
        check_number("dropout", self.dropout, 0.0, 1.0, ModelConfigError)
        check_number("attn_dropout", self.attn_dropout, 0.0, 1.0, ModelConfigError)
        if self.backbone_channels[-1] != self.embed_dim:
            raise ModelConfigError(
                f"backbone_channels[-1]={self.backbone_channels[-1]} must equal embed_dim={self.embed_dim} "
                "(the raw template features are the Transformer's keys/values)"
            )
        if self.embed_dim % self.num_heads:
            raise ModelConfigError(
                f"embed_dim={self.embed_dim} must be divisible by num_heads={self.num_heads}"
            )
        if (self.embed_dim // 2) * 2 != self.embed_dim:
            raise ModelConfigError(f"embed_dim={self.embed_dim} must be even (row + column position codes)")
        if self.head_channels % self.head_groups:
            raise ModelConfigError(
                f"head_channels={self.head_channels} must be divisible by head_groups={self.head_groups}"
            )

    # -- derived sizes -----------------------------------------------------------------------------------------
    @property
    def num_windows(self) -> int:
        return 16

    @property
    def num_coarse_windows(self) -> int:
        return self.num_windows - self.num_fine_windows

    @property
    def num_tokens(self) -> int:
        """Dynamic tokens per frame: 16 per fine window, 4 per coarse one (196 for the official split)."""
        return self.num_fine_windows * 16 + self.num_coarse_windows * 4

    # -- (de)serialisation -------------------------------------------------------------------------------------
    def to_dict(self) -> dict[str, Any]:
        out = dataclasses.asdict(self)
        out["backbone_channels"] = list(self.backbone_channels)
        return out

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> SGDViTConfig:
        """Build from a plain dict (YAML / JSON); unknown keys are errors."""
        known = {f.name for f in dataclasses.fields(cls)}
        unknown = sorted(set(data) - known)
        if unknown:
            raise ModelConfigError(f"unknown model config keys {unknown}; allowed: {sorted(known)}")
        values = dict(data)
        if "backbone_channels" in values:
            values["backbone_channels"] = tuple(values["backbone_channels"])
        return cls(**values)


def make_config(variant: str = "reference", **overrides: Any) -> SGDViTConfig:
    """The named preset with `overrides` applied (each checked like any config value)."""
    check_choice("variant", variant, VARIANTS, ModelConfigError)
    base = PRESETS[variant].to_dict()
    known = set(base)
    unknown = sorted(set(overrides) - known)
    if unknown:
        raise ModelConfigError(f"unknown model config keys {unknown}; allowed: {sorted(known)}")
    base.update(overrides)
    return SGDViTConfig.from_dict(base)


def _check_int(key: str, value: object, lo: int, hi: int) -> None:
    check_number(key, value, lo, hi, ModelConfigError, integer=True)


REFERENCE = SGDViTConfig()

# The pretrained-backbone variant. Widths are sized for two CPU cores: the reference's 384/256-wide blocks
# train at 3-8 pairs/s here; these at tens of pairs/s, and run a tracking step in a few milliseconds.
MOBILE = SGDViTConfig(
    variant="mobile",
    backbone="mobilenetv3",
    backbone_channels=(*MOBILE_STAGE_WIDTHS, 128),
    mining_dim=128,
    mlp_ratio=2,
    embed_dim=128,
    num_heads=4,
    ffn_dim=256,
    head_channels=128,
    head_groups=16,
    head_depth=3,
    decoder_residual="encoder",  # the paper's Eq. 6: the F_l evidence the encoder gathered reaches the heads
    attn_dropout=0.0,  # sampling the attention dropout mask took 12 % of a CPU training step
)

TINY = SGDViTConfig(
    variant="tiny",
    backbone_channels=(8, 16, 24, 24, 32),
    mining_dim=24,
    mlp_ratio=2,
    embed_dim=32,
    num_heads=4,
    ffn_dim=64,
    head_channels=32,
    head_groups=8,
    head_depth=2,
)

PRESETS: dict[str, SGDViTConfig] = {"reference": REFERENCE, "mobile": MOBILE, "tiny": TINY}
