"""Inference twins of an SGDViT model: BatchNorm folded, channels_last, weights pre-cast and pre-packed.

Built lazily by `SGDViT.track_features` in eval mode (one per precision) and rebuilt whenever a weight of the
source model changes, so per-frame calls pay no weight cast or reorder, no BatchNorm pass, no layout
conversion, and half the small ops (merged head towers, merged fusion / sampling stacks). Same maths.
"""
from __future__ import annotations

import itertools
import logging

import torch
import torch.nn.functional as F
from torch import nn
from torch.nn.utils.fusion import fuse_conv_bn_eval

from tracker.model.backbone import ConvBN
from tracker.model.blocks import ConvBNReLU
from tracker.model.filtering_transformer import LearnedPosition2D, SharedMultiheadAttention
from tracker.model.heads import ClassificationRegressionHeads
from tracker.model.mobile_backbone import FeatureAdapter
from tracker.model.saliency_mining import depthwise_xcorr

log = logging.getLogger(__name__)

# modules kept in fp32 in a bf16 twin: the saliency map's 1x1 projection feeds an argmax (window order)
FP32_MODULES = ("saliency_mining.saliency_map_head",)


def weights_key(model: nn.Module, tensors: tuple[torch.Tensor, ...] | None = None) -> tuple:
    """Identity + in-place version of every parameter and buffer (or of `tensors`, the model's own listed
    earlier): changes when any weight changes.

    Inference tensors (weights created inside torch.inference_mode) carry no version counter; for those only
    a replacement of the tensor is seen, not an in-place edit made inside inference mode.
    """
    listed = (*model.parameters(), *model.buffers()) if tensors is None else tensors
    return tuple((t.data_ptr(), -1 if t.is_inference() else t._version, t.dtype, t.device) for t in listed)


_REGISTRATIONS = [0]  # bumped whenever any module anywhere registers a parameter, buffer or submodule


def _registered(*_args: object) -> None:
    _REGISTRATIONS[0] += 1


for _hook in (nn.modules.module.register_module_parameter_registration_hook,
              nn.modules.module.register_module_buffer_registration_hook,
              nn.modules.module.register_module_module_registration_hook):
    _hook(_registered)


def note_conversion() -> None:
    """A module was converted (`_apply`: .to(), .half()...), which may swap its tensors without registering."""
    _registered()


def cached_weights_key(model: nn.Module) -> tuple:
    """weights_key(model) with the module tree's tensors listed again only after a parameter, buffer or submodule
    was registered anywhere (torch's global registration hooks) or a model converted (`note_conversion`): the
    per-frame twin check is one pass over the tensors (0.1 ms on the mobile model), not a walk of the tree (0.6)."""
    epoch = _REGISTRATIONS[0]
    cached = model.__dict__.get("_weights_tensors")
    if cached is None or cached[0] != epoch:
        cached = (epoch, (*model.parameters(), *model.buffers()))
        model.__dict__["_weights_tensors"] = cached
    return weights_key(model, cached[1])


_CONV_POINTWISE = getattr(torch.ops.mkldnn, "_convolution_pointwise", None)


def _packing_available() -> bool:
    return (_CONV_POINTWISE is not None and torch.backends.mkldnn.is_available()
            and hasattr(torch._C._nn, "mkldnn_reorder_conv2d_weight"))


class PackedConv2d(nn.Module):
    """A Conv2d whose weight is reordered once into oneDNN's blocked layout (per input shape) and reused.

    Plain F.conv2d reorders the weight on every call, which costs as much as the arithmetic for the small
    late-stage maps. Used on CPU without autograd; anything else falls back to the wrapped conv.
    """

    def __init__(self, conv: nn.Conv2d, relu: bool = False, gelu: bool = False) -> None:
        super().__init__()
        self.conv = conv
        self.relu = relu  # ReLU fused into the oneDNN call
        self.gelu = gelu  # exact (erf) GELU fused into the oneDNN call
        self.attr = "relu" if relu else "gelu" if gelu else "none"
        self._packed: dict[tuple, torch.Tensor] = {}

    @property
    def weight(self) -> torch.Tensor:
        return self.conv.weight

    @property
    def bias(self) -> torch.Tensor | None:
        return self.conv.bias

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        c = self.conv
        w = c.weight
        tracing = torch.jit.is_tracing()
        if (x.device.type != "cpu" or torch.is_grad_enabled() or not isinstance(c.padding, tuple)
                or x.dim() != 4 or tracing):
            # traced (sgdvit.TrackGraph): the packed op does not trace, so the plain conv, which reorders its
            # weight on each call (alone: as fast for the mobile model, ~10 % slower for the reference one)
            y = c(x.to(w.dtype) if tracing else x)
            return torch.relu(y) if self.relu else F.gelu(y) if self.gelu else y
        x = x.to(w.dtype)
        key = (tuple(x.shape), w.dtype)
        packed = self._packed.get(key)
        if packed is None:
            packed = torch._C._nn.mkldnn_reorder_conv2d_weight(
                w.detach().contiguous().to_mkldnn(), list(c.padding), list(c.stride), list(c.dilation), c.groups,
                list(x.shape))
            self._packed[key] = packed
        bias = c.bias.detach() if c.bias is not None else None
        return _CONV_POINTWISE(x, packed, bias, list(c.padding), list(c.stride), list(c.dilation), c.groups,
                               self.attr, [], "none" if self.gelu else "")


class ConvMLP(nn.Module):
    """The spatial-fusion MLP (Linear-GELU-Linear per position) as two packed 1x1 convs, GELU fused.

    Works on the channels_last map directly: no permute / reshape to rows and back.
    """

    def __init__(self, mlp: nn.Module) -> None:
        super().__init__()
        self.fc1 = PackedConv2d(_linear_as_conv(mlp.fc1), gelu=True)
        self.fc2 = PackedConv2d(_linear_as_conv(mlp.fc2))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.fc2(self.fc1(x))


def _linear_as_conv(linear: nn.Linear) -> nn.Conv2d:
    conv = nn.Conv2d(linear.in_features, linear.out_features, 1)
    conv.weight.data = linear.weight.data.reshape(linear.out_features, linear.in_features, 1, 1).clone()
    conv.bias.data = linear.bias.data.clone()
    return conv


def deconv_as_conv(deconv: nn.ConvTranspose2d) -> nn.Conv2d:
    """A stride-1, unpadded ConvTranspose2d as the equivalent Conv2d (padding k-1, flipped, in/out swapped)."""
    k = deconv.kernel_size
    if deconv.stride != (1, 1) or deconv.padding != (0, 0) or deconv.output_padding != (0, 0) \
            or deconv.dilation != (1, 1):
        raise ValueError("only stride-1, unpadded, undilated deconvolutions convert to a plain conv")
    g = deconv.groups
    conv = nn.Conv2d(deconv.in_channels, deconv.out_channels, k, padding=(k[0] - 1, k[1] - 1), groups=g)
    w = deconv.weight.data  # [in, out/g, kh, kw]
    in_g = deconv.in_channels // g
    parts = [w[i * in_g:(i + 1) * in_g].transpose(0, 1).flip(-1, -2) for i in range(g)]
    conv.weight.data = torch.cat(parts, 0).contiguous()
    conv.bias.data = deconv.bias.data.clone()
    return conv.to(dtype=w.dtype)


def _pack_convs(model: nn.Module) -> None:
    """Wrap every Conv2d (and stride-1 deconvolution) of `model` in a PackedConv2d, fusing a following ReLU."""
    for unit in list(model.modules()):  # conv units: ReLU moves into the conv (it commutes with max-pool)
        if isinstance(unit, (ConvBN, ConvBNReLU)) and isinstance(unit.bn, nn.Identity) \
                and isinstance(unit.act, nn.ReLU):
            conv = deconv_as_conv(unit.conv) if isinstance(unit.conv, nn.ConvTranspose2d) else unit.conv
            unit.conv = PackedConv2d(conv, relu=True)
            unit.act = nn.Identity()
    for seq in list(model.modules()):  # conv, ReLU pairs inside Sequentials (the merged branch stack)
        if not isinstance(seq, nn.Sequential):
            continue
        names = list(seq._modules)
        for a, b in itertools.pairwise(names):
            conv, act = seq._modules[a], seq._modules[b]
            if isinstance(conv, (nn.Conv2d, nn.ConvTranspose2d)) and isinstance(act, nn.ReLU):
                conv = deconv_as_conv(conv) if isinstance(conv, nn.ConvTranspose2d) else conv
                seq._modules[a] = PackedConv2d(conv, relu=True)
                seq._modules[b] = nn.Identity()
    targets = [(parent, name, child) for parent in model.modules() for name, child in parent.named_children()
               if type(child) is nn.Conv2d and not isinstance(parent, PackedConv2d)]
    for parent, name, child in targets:
        setattr(parent, name, PackedConv2d(child))


def _fold_batchnorm(model: nn.Module) -> None:
    for seq in list(model.modules()):  # conv, BatchNorm pairs inside Sequentials (the MobileNetV3 blocks)
        if isinstance(seq, nn.Sequential):
            for a, b in itertools.pairwise(list(seq._modules)):
                conv, bn = seq._modules[a], seq._modules[b]
                if type(conv) is nn.Conv2d and isinstance(bn, nn.BatchNorm2d):
                    seq._modules[a] = fuse_conv_bn_eval(conv, bn)
                    seq._modules[b] = nn.Identity()
    for module in model.modules():
        if isinstance(module, (ConvBN, ConvBNReLU, FeatureAdapter)) and isinstance(module.bn, nn.BatchNorm2d):
            transposed = isinstance(module.conv, nn.ConvTranspose2d)
            module.conv = fuse_conv_bn_eval(module.conv, module.bn, transpose=transposed)
            module.bn = nn.Identity()


class MergedHeads(nn.Module):
    """The two towers of ClassificationRegressionHeads run side by side as one tower of twice the width.

    Block 0 concatenates the two convs' output channels; later blocks are 2-group convs (block-diagonal), and
    GroupNorm with twice the groups normalises exactly the same channel groups. Same maths, half the ops.
    """

    def __init__(self, heads: ClassificationRegressionHeads) -> None:
        super().__init__()
        blocks = []
        for i, (a, b) in enumerate(zip(heads.loc_tower.blocks, heads.cls_tower.blocks)):
            groups = 1 if i == 0 else 2
            conv = nn.Conv2d(a.conv.in_channels * groups, a.conv.out_channels * 2, a.conv.kernel_size,
                             padding=a.conv.padding, groups=groups)
            conv.weight.data = torch.cat([a.conv.weight.data, b.conv.weight.data], 0)
            conv.bias.data = torch.cat([a.conv.bias.data, b.conv.bias.data], 0)
            norm = nn.GroupNorm(a.norm.num_groups * 2, a.norm.num_channels * 2, eps=a.norm.eps)
            norm.weight.data = torch.cat([a.norm.weight.data, b.norm.weight.data], 0)
            norm.bias.data = torch.cat([a.norm.bias.data, b.norm.bias.data], 0)
            blocks += [conv, norm, nn.ReLU(inplace=True)]
        self.tower = nn.Sequential(*blocks)
        width = heads.loc_out.in_channels
        self.out = nn.Conv2d(2 * width, 8, 3, padding=1, groups=2)  # [loc 4 | cls1 2, cls2 1, unused 1]
        weight = torch.zeros(8, width, 3, 3)
        bias = torch.zeros(8)
        weight[0:4], bias[0:4] = heads.loc_out.weight.data, heads.loc_out.bias.data
        weight[4:6], bias[4:6] = heads.cls1.weight.data, heads.cls1.bias.data
        weight[6:7], bias[6:7] = heads.cls2.weight.data, heads.cls2.bias.data
        self.out.weight.data = weight
        self.out.bias.data = bias

    def forward(self, x: torch.Tensor) -> dict[str, torch.Tensor]:
        out = self.out(self.tower(x))
        return {"loc": out[:, 0:4], "cls1": out[:, 4:6], "cls2": out[:, 6:7]}


def _pair_conv(a: nn.Module, b: nn.Module) -> nn.Module:
    """Two same-shaped (BN-folded) convs side by side as one 2-group conv on concatenated channels."""
    if isinstance(a, nn.ConvTranspose2d):
        conv: nn.Module = nn.ConvTranspose2d(a.in_channels * 2, a.out_channels * 2, a.kernel_size,
                                             stride=a.stride, groups=2)
    else:
        conv = nn.Conv2d(a.in_channels * 2, a.out_channels * 2, a.kernel_size, stride=a.stride, groups=2)
    conv.weight.data = torch.cat([a.weight.data, b.weight.data], 0)
    conv.bias.data = torch.cat([a.bias.data, b.bias.data], 0)
    return conv


class MergedBranches(nn.Module):
    """Saliency mining's channel fusion and the feature adjustment sampling run as one 2-group conv stack.

    From their 21x21 inputs on (the MLP-fused similarity and the 2x2-reduced search), both branches are
    4x4 conv -> 3x3 conv -> 3x3 conv -> 3x3 deconv with ReLUs; grouped convs compute both at once.
    Returns (F_l, M, F'_h) like the two modules it replaces.
    """

    def __init__(self, mining: nn.Module, sampling: nn.Module) -> None:
        super().__init__()
        self.spatial_fusion = mining.spatial_fusion
        self.reduce = sampling.reduce
        fusion = mining.channel_fusion
        layers: list[nn.Module] = []
        for a, b in ((fusion.conv1, sampling.conv1), (fusion.conv2, sampling.conv2),
                     (fusion.conv3, sampling.conv3), (fusion.deconv, sampling.deconv)):
            if not (isinstance(a.bn, nn.Identity) and isinstance(b.bn, nn.Identity)):
                raise TypeError("MergedBranches needs BatchNorm folded into the convs first")
            layers += [_pair_conv(a.conv, b.conv), nn.ReLU(inplace=True)]
        self.stack = nn.Sequential(*layers)
        self.saliency_map_head = mining.saliency_map_head
        self.saliency_feature_head = mining.saliency_feature_head

    def forward(self, adjusted: torch.Tensor, kernel: torch.Tensor
                ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        similarity = self.spatial_fusion(depthwise_xcorr(adjusted, kernel))
        reduced = self.reduce(adjusted)
        both = self.stack(torch.cat([similarity.to(reduced.dtype), reduced], dim=1))
        half = both.shape[1] // 2
        fused, fine = both[:, :half], both[:, half:]
        with torch.autocast(fused.device.type, enabled=False):
            saliency = self.saliency_map_head(fused.to(self.saliency_map_head.conv.weight.dtype))
        return self.saliency_feature_head(fused), saliency, fine


class CachedPosition2D(nn.Module):
    """Position codes of a frozen LearnedPosition2D, computed once per (height, width, dtype)."""

    def __init__(self, source: LearnedPosition2D) -> None:
        super().__init__()
        self.source = source
        self._cache: dict[tuple[int, int, torch.dtype | None], torch.Tensor] = {}

    def forward(self, height: int, width: int, dtype: torch.dtype | None = None) -> torch.Tensor:
        key = (height, width, dtype)
        if key not in self._cache:
            self._cache[key] = self.source(height, width, dtype).detach().clone()
        return self._cache[key]


def build_twin(source: nn.Module, dtype: torch.dtype, pack_weights: bool = True) -> nn.Module:
    """A detached eval-only copy of `source` with folded BatchNorm, channels_last and `dtype` weights.

    `pack_weights` keeps conv weights in oneDNN's blocked layout on CPU (off for ONNX export).
    """
    twin = type(source)(source.config)  # an SGDViT; by its type, so that this module needs not import sgdvit
    twin.load_state_dict(source.state_dict())
    twin.eval().requires_grad_(False)
    twin.is_inference_twin = True
    _fold_batchnorm(twin)
    twin.heads = MergedHeads(twin.heads)
    device = next(source.parameters()).device
    pack = pack_weights and device.type == "cpu" and _packing_available()
    if pack:
        twin.saliency_mining.spatial_fusion = ConvMLP(twin.saliency_mining.spatial_fusion)
    twin.merged_branches = MergedBranches(twin.saliency_mining, twin.adjustment_sampling)
    twin.filtering_transformer.position = CachedPosition2D(twin.filtering_transformer.position)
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
    if pack:
        _pack_convs(twin)
    log.debug("built %s inference twin of SGDViT (%s) on %s", dtype, source.config.variant, device)
    return twin.to(device)
