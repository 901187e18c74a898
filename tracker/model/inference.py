"""Inference twins of an SGDViT model: BatchNorm folded into the convs, channels_last, weights pre-cast.

Built lazily by `SGDViT.track_features` in eval mode (one per precision) and rebuilt whenever a weight of the
source model changes, so per-frame calls pay no weight cast, no BatchNorm pass and no layout conversion.
"""
from __future__ import annotations

import logging

import torch
from torch import nn
from torch.nn.utils.fusion import fuse_conv_bn_eval

from tracker.model.backbone import ConvBN
from tracker.model.blocks import ConvBNReLU
from tracker.model.filtering_transformer import SharedMultiheadAttention

log = logging.getLogger(__name__)

# modules kept in fp32 in a bf16 twin: the saliency map's 1x1 projection feeds an argmax (window order)
FP32_MODULES = ("saliency_mining.saliency_map_head",)


def weights_key(model: nn.Module) -> tuple:
    """Identity + in-place version of every parameter and buffer: changes when any weight changes.

    Inference tensors (weights created inside torch.inference_mode) carry no version counter; for those only
    a replacement of the tensor is seen, not an in-place edit made inside inference mode.
    """
    return tuple((t.data_ptr(), -1 if t.is_inference() else t._version, t.dtype, t.device)
                 for t in (*model.parameters(), *model.buffers()))


def _fold_batchnorm(model: nn.Module) -> None:
    for module in model.modules():
        if isinstance(module, (ConvBN, ConvBNReLU)) and isinstance(module.bn, nn.BatchNorm2d):
            transposed = isinstance(module.conv, nn.ConvTranspose2d)
            module.conv = fuse_conv_bn_eval(module.conv, module.bn, transpose=transposed)
            module.bn = nn.Identity()


def build_twin(source: nn.Module, dtype: torch.dtype) -> nn.Module:
    """A detached eval-only copy of `source` with folded BatchNorm, channels_last and `dtype` weights."""
    from tracker.model.sgdvit import SGDViT

    twin = SGDViT(source.config)
    twin.load_state_dict(source.state_dict())
    twin.eval().requires_grad_(False)
    twin.is_inference_twin = True
    _fold_batchnorm(twin)
    if dtype != torch.float32:
        for name, module in twin.named_modules():
            if any(name == keep or name.startswith(keep + ".") for keep in FP32_MODULES):
                continue
            if isinstance(module, (nn.Conv2d, nn.ConvTranspose2d, nn.Linear)):
                module.to(dtype)
            elif isinstance(module, SharedMultiheadAttention):
                module.in_proj_weight.data = module.in_proj_weight.data.to(dtype)
                module.in_proj_bias.data = module.in_proj_bias.data.to(dtype)
    twin.to(memory_format=torch.channels_last)
    device = next(source.parameters()).device
    log.debug("built %s inference twin of SGDViT (%s) on %s", dtype, source.config.variant, device)
    return twin.to(device)
