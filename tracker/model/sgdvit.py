"""The SGDViT network: backbone -> saliency mining + adjustment sampling -> adaption embedding ->
filtering Transformer -> heads. Template work runs once per target (`template_features`), the rest per frame.
"""
from __future__ import annotations

import logging
import warnings
from dataclasses import dataclass
from typing import Any

import torch
from torch import nn

from tracker.model.adaption_embedding import SaliencyAdaptionEmbedding
from tracker.model.adjustment_sampling import FeatureAdjustmentSampling
from tracker.model.backbone import AlexNetBackbone
from tracker.model.config import SGDViTConfig, make_config
from tracker.model.filtering_transformer import SaliencyFilteringTransformer
from tracker.model.heads import ClassificationRegressionHeads
from tracker.model.inference import build_twin, cached_weights_key, note_conversion
from tracker.model.mobile_backbone import MobileBackbone
from tracker.model.saliency_mining import ObjectSaliencyMining
from tracker.types import TrackerError

log = logging.getLogger(__name__)

ARCHITECTURE = "sgdvit"
BACKBONE_LAYERS = frozenset({1, 2, 3, 4, 5})


@dataclass(frozen=True)
class TemplateFeatures:
    """Everything the per-frame path needs from the template, computed once per target.

    zf: backbone output [B,C,6,6]; kernel: adjusted template [B,D,2,2] (correlation kernel);
    key / value: the template's projected attention heads [B,h,36,C/h].
    """

    zf: torch.Tensor
    kernel: torch.Tensor
    key: torch.Tensor
    value: torch.Tensor

    @property
    def batch(self) -> int:
        return int(self.kernel.shape[0])

    def to(self, *args: Any, **kwargs: Any) -> TemplateFeatures:
        return TemplateFeatures(*(t.to(*args, **kwargs) for t in (self.zf, self.kernel, self.key, self.value)))

    def detach(self) -> TemplateFeatures:
        return TemplateFeatures(*(t.detach() for t in (self.zf, self.kernel, self.key, self.value)))


class SGDViT(nn.Module):
    """Saliency-guided dynamic vision Transformer (ICRA 2023) for a 127 template and a 287 search crop.

    Inputs are raw BGR pixels, float32 in 0..255, no normalisation. In eval mode the saliency mask uses no
    random noise (noise-free argmax), so inference is deterministic.
    """

    def __init__(self, config: SGDViTConfig) -> None:
        super().__init__()
        self.config = config
        c = config
        if c.backbone == "mobilenetv3":
            self.backbone: nn.Module = MobileBackbone(c.backbone_channels[-1])
        else:
            self.backbone = AlexNetBackbone(c.backbone_channels)
        self.saliency_mining = ObjectSaliencyMining(c.backbone_channels[-1], c.mining_dim, c.mlp_ratio,
                                                    c.embed_dim)
        self.adjustment_sampling = FeatureAdjustmentSampling(c.mining_dim, c.embed_dim)
        self.adaption_embedding = SaliencyAdaptionEmbedding(c.embed_dim, c.num_fine_windows, c.window_mode,
                                                            c.gumbel_tau, c.window_cells)
        self.filtering_transformer = SaliencyFilteringTransformer(c.embed_dim, c.num_heads, c.ffn_dim,
                                                                  c.dropout, c.attn_dropout, c.pos_table_size,
                                                                  c.decoder_residual)
        self.heads = ClassificationRegressionHeads(c.embed_dim, c.head_channels, c.head_depth, c.head_groups)
        self._trainable_backbone: frozenset[int] = BACKBONE_LAYERS
        self._backbone_bn_frozen = False
        self.is_inference_twin = False
        self.use_inference_twin = True  # eval + no grad: run a BN-folded channels_last copy (see inference.py)
        # the twin's per-frame step as one traced graph (see _track_graph); off: the twin's Python modules
        self.use_traced_graph = True
        # plain dicts, not registered submodules: twins and graphs never appear in state_dict() or parameters()
        object.__setattr__(self, "_twins", {})
        object.__setattr__(self, "_graphs", {})
        self._graph_failed = False

    # -- training controls -------------------------------------------------------------------------------------
    def set_backbone_trainable(self, layers: set[int] | frozenset[int], freeze_bn: bool = False) -> None:
        """Train only these backbone layers (1..5); the others get requires_grad off and BatchNorm in eval.

        `freeze_bn` keeps the trained layers' BatchNorm in eval too (their statistics stay the pretrained ones;
        affine weights still train): small batches of a small dataset otherwise drag a pretrained backbone's
        statistics away from what its weights expect."""
        self._backbone_bn_frozen = bool(freeze_bn)
        layers = frozenset(int(i) for i in layers)
        if not layers <= BACKBONE_LAYERS:
            raise TrackerError(f"backbone layers must be a subset of {sorted(BACKBONE_LAYERS)}; "
                               f"got {sorted(layers)}")
        self._trainable_backbone = layers
        for index, layer in self.backbone.layers().items():
            for p in layer.parameters():
                p.requires_grad_(index in layers)
        self.train(self.training)

    def set_inference_gumbel(self, seed: int | None) -> None:
        """Sample the saliency mask's Gumbel noise in eval mode too, from a generator seeded with `seed`, as the
        authors' code does at inference (so the paper's figures come from random draws); None turns it off
        (the default: the noise-free argmax, deterministic)."""
        if seed is None:
            self.adaption_embedding.inference_generator = None
            return
        if isinstance(seed, bool) or not isinstance(seed, int) or not 0 <= seed < 2**63:
            raise TrackerError(f"gumbel seed={seed!r} must be an integer in [0, 2**63) or None")
        self.adaption_embedding.inference_generator = torch.Generator(device="cpu").manual_seed(seed)

    @property
    def trainable_backbone_layers(self) -> frozenset[int]:
        return self._trainable_backbone

    def train(self, mode: bool = True) -> SGDViT:
        super().train(mode)
        for index, layer in self.backbone.layers().items():
            if index not in self._trainable_backbone:
                layer.eval()  # frozen layers keep their BatchNorm running statistics
            elif self._backbone_bn_frozen:
                for m in layer.modules():
                    if isinstance(m, nn.modules.batchnorm._BatchNorm):
                        m.eval()
        return self

    def _apply(self, fn, recurse: bool = True):  # type: ignore[no-untyped-def]
        note_conversion()  # .to() / .half() may swap tensors without registering them: the twin check relists
        return super()._apply(fn, recurse)

    # -- inference ---------------------------------------------------------------------------------------------
    def _param_dtype(self) -> torch.dtype:
        return self.backbone.stem_weight.dtype

    def _check_crop(self, name: str, t: object, side: int) -> torch.Tensor:
        expected = f"float tensor [B,3,{side},{side}] of dtype {self._param_dtype()}"
        if not isinstance(t, torch.Tensor):
            raise TrackerError(f"{name}: expected {expected}; received {type(t).__name__}")
        if t.ndim != 4 or t.shape[1] != 3 or tuple(t.shape[2:]) != (side, side) or t.shape[0] < 1:
            raise TrackerError(f"{name}: expected shape [B,3,{side},{side}]; received {list(t.shape)}")
        if t.dtype != self._param_dtype():
            raise TrackerError(f"{name}: expected dtype {self._param_dtype()}; received {t.dtype}")
        return t

    def template_features(self, z: torch.Tensor) -> TemplateFeatures:
        """Template crop [B,3,127,127] (raw BGR 0..255) -> cached TemplateFeatures."""
        z = self._check_crop("template z", z, self.config.template_size_px)
        zf = self.backbone(z)
        kernel = self.saliency_mining.adjust(zf)
        key, value = self.filtering_transformer.template_kv(zf)
        return TemplateFeatures(zf, kernel, key, value)

    def _as_template(self, zf: TemplateFeatures | torch.Tensor) -> TemplateFeatures:
        if isinstance(zf, TemplateFeatures):
            return zf
        c = self.config.embed_dim
        if not isinstance(zf, torch.Tensor) or zf.ndim != 4 or tuple(zf.shape[1:]) != (c, 6, 6):
            got = list(zf.shape) if isinstance(zf, torch.Tensor) else type(zf).__name__
            raise TrackerError(f"template features: expected TemplateFeatures or a tensor [B,{c},6,6]; "
                               f"received {got}")
        kernel = self.saliency_mining.adjust(zf)
        key, value = self.filtering_transformer.template_kv(zf)
        return TemplateFeatures(zf, kernel, key, value)

    def _twin_for_call(self) -> SGDViT | None:
        """The inference twin to run this call on, or None to run this module itself."""
        if self.is_inference_twin or not self.use_inference_twin or self.training or torch.is_grad_enabled():
            return None
        device = self.backbone.stem_weight.device.type
        dtype = self._param_dtype()
        if torch.is_autocast_enabled(device):
            dtype = torch.get_autocast_dtype(device)
            if dtype not in (torch.bfloat16, torch.float16):
                return None
        key = cached_weights_key(self)
        cached = self._twins.get(dtype)
        if cached is None or cached[0] != key:
            self._twins.clear() if cached is not None else None
            with torch.autocast(device, enabled=False):
                self._twins[dtype] = (key, build_twin(self, dtype))
        twin = self._twins[dtype][1]
        twin.adaption_embedding.inference_generator = self.adaption_embedding.inference_generator
        return twin

    def track_features(self, zf: TemplateFeatures | torch.Tensor, x: torch.Tensor,
                       return_extras: bool = False, window_order: torch.Tensor | None = None,
                       return_search_features: bool = False) -> dict[str, torch.Tensor]:
        """Per-frame path: cached template + search crop [B,3,287,287] -> dict(loc, cls1, cls2) (fp32).

        `return_extras` adds "saliency" (M), "mask" (P) and "window_order" for inspection;
        `return_search_features` adds "search_features", the backbone map xf [B,C,26,26] (fp32; cell k at
        crop pixel `backbone.FEATURE_OFFSET_PX` + 8k), for the tracker's template-similarity check;
        `window_order` [B,16] forces the saliency-adaption window order (analysis / precision tests).
        """
        x = self._check_crop("search x", x, self.config.search_size_px)
        twin = self._twin_for_call()
        if twin is not None:
            if not isinstance(zf, TemplateFeatures):
                zf = self._as_template(zf)
            # the crop to the twin's weight dtype, then layout (two plain copies beat one strided cast)
            x = x.to(twin.backbone.stem_weight.dtype).contiguous(memory_format=torch.channels_last)
            if self.use_traced_graph and not return_extras and window_order is None:
                graph = twin._track_graph(zf, x, return_search_features)
                if graph is not None:
                    return graph(zf, x)
            return twin._track(zf, x, return_extras, window_order, return_search_features)
        return self._track(self._as_template(zf), x, return_extras, window_order, return_search_features)

    def _track_graph(self, tf: TemplateFeatures, x: torch.Tensor, search_features: bool) -> TrackGraph | None:
        """On an inference twin: its per-frame step for these input shapes, traced once into a TorchScript graph
        (None where the graph does not apply: Gumbel noise drawn at inference, or tracing failed here before).

        Why: in eager mode every module call and op of the step goes through Python and takes the GIL back;
        beside other Python threads (the link's sender, a lost-target search, the recorder) each take can wait,
        and the sender waits for the step. The graph runs the whole step in C++ with the GIL released. Same ops:
        the outputs agree with the eager twin to bf16 rounding (tests/tracker/test_model_inference_twin.py)."""
        if self.adaption_embedding.inference_generator is not None or self._graph_failed:
            return None
        device = x.device.type
        autocast = torch.get_autocast_dtype(device) if torch.is_autocast_enabled(device) else None
        key = (tuple(x.shape), x.dtype, tuple(tuple(t.shape) for t in (tf.zf, tf.kernel, tf.key, tf.value)),
               tf.zf.dtype, search_features, autocast)
        graph = self._graphs.get(key)
        if graph is None:
            try:
                graph = TrackGraph(self, tf, x, search_features)
            except Exception as exc:  # noqa: BLE001 - any tracing failure: the eager twin runs, as before
                log.warning("SGDViT per-frame step could not be traced (%s: %s); running it eagerly",
                            type(exc).__name__, exc)
                self._graph_failed = True
                return None
            self._graphs[key] = graph
        return graph

    def _track(self, tf: TemplateFeatures, x: torch.Tensor, return_extras: bool,
               window_order: torch.Tensor | None, return_search_features: bool = False
               ) -> dict[str, torch.Tensor]:
        if tf.batch not in (1, x.shape[0]):
            raise TrackerError(f"template batch {tf.batch} does not match search batch {x.shape[0]} "
                               "(expected equal, or a template batch of 1)")
        xf = self.backbone(x)
        adjusted = self.saliency_mining.adjust(xf)
        merged = getattr(self, "merged_branches", None)  # inference twins only (see inference.py)
        if merged is not None:
            saliency_features, saliency, fine_features = merged(adjusted, tf.kernel)
        else:
            saliency_features, saliency = self.saliency_mining(adjusted, tf.kernel)
            fine_features = self.adjustment_sampling(adjusted)
        tokens, mask, order = self.adaption_embedding(fine_features, saliency, window_order)
        side = self.adaption_embedding.map_side
        refined = self.filtering_transformer(tokens, side, saliency_features, (tf.key, tf.value))
        b, _, c = refined.shape
        token_map = refined.reshape(b, side, side, c).permute(0, 3, 1, 2)
        out = {k: v.float() for k, v in self.heads(token_map).items()}
        if return_search_features:
            out["search_features"] = xf.float()
        if return_extras:
            out["saliency"] = saliency.float()
            out["mask"] = mask.float()
            out["window_order"] = order
        return out

    def forward(self, z: torch.Tensor, x: torch.Tensor) -> dict[str, torch.Tensor]:
        """Training entry: template [B,3,127,127] and search [B,3,287,287] -> loc, cls1, cls2, saliency, mask."""
        return self.track_features(self.template_features(z), x, return_extras=True)


class _TrackStep(nn.Module):
    """An inference twin's `_track` over plain tensors, returning a tuple (what torch.jit.trace takes)."""

    def __init__(self, twin: SGDViT, search_features: bool) -> None:
        super().__init__()
        self.twin = twin
        self.search_features = search_features

    def forward(self, zf: torch.Tensor, kernel: torch.Tensor, key: torch.Tensor, value: torch.Tensor,
                x: torch.Tensor) -> tuple[torch.Tensor, ...]:
        out = self.twin._track(TemplateFeatures(zf, kernel, key, value), x, False, None, self.search_features)
        return tuple(out[k] for k in TrackGraph.keys(self.search_features))


class TrackGraph:
    """An inference twin's per-frame step traced once for fixed input shapes (SGDViT._track_graph).

    Traced under the caller's autocast state, so the casts autocast made are recorded in the graph (and the
    saliency projection's fp32 island stays fp32); it then runs with autocast off, the recorded casts standing
    in for it. The data-dependent parts (the saliency argmax, the window order, the gathers) are tensor ops and
    stay dynamic; only shapes are fixed, and they are part of the cache key. Called from two threads at once
    (track() and a lost-target search) it needs no lock: a TorchScript graph keeps no state between runs.
    """

    def __init__(self, twin: SGDViT, tf: TemplateFeatures, x: torch.Tensor, search_features: bool) -> None:
        self.search_features = search_features
        self.device_type = x.device.type
        with warnings.catch_warnings():
            # torch.jit.trace is marked deprecated in favour of torch.compile / torch.export; neither runs a
            # whole graph without the GIL on the CPU here (export runs Python, compile needs a compiler and
            # minutes of start-up). Should a later torch drop tracing, _track_graph falls back to eager.
            warnings.filterwarnings("ignore", message=r".*torch\.jit\.trace.* is deprecated")
            # the shapes read into Python ints (kernel sizes, batch) are frozen, which is right: they are part
            # of the cache key. No tensor value is read into Python on this path (tests compare graph and eager
            # twin on different crops, so a frozen value would show).
            warnings.simplefilter("ignore", torch.jit.TracerWarning)
            self.module = torch.jit.trace(_TrackStep(twin, search_features),
                                          (tf.zf, tf.kernel, tf.key, tf.value, x), check_trace=False)

    @staticmethod
    def keys(search_features: bool) -> tuple[str, ...]:
        return ("loc", "cls1", "cls2", "search_features") if search_features else ("loc", "cls1", "cls2")

    def __call__(self, tf: TemplateFeatures, x: torch.Tensor) -> dict[str, torch.Tensor]:
        with torch.autocast(self.device_type, enabled=False):
            out = self.module(tf.zf, tf.kernel, tf.key, tf.value, x)
        return dict(zip(self.keys(self.search_features), out))


def build_sgdvit(variant: str = "reference", **overrides: Any) -> SGDViT:
    """Build SGDViT from a preset ("reference" = the official model; "mobile" = NanoTrack v2's MobileNetV3
    backbone with narrower SGDViT blocks, random weights until `load_nanotrack_backbone` or a checkpoint;
    "tiny" = narrow, for tests)."""
    config = overrides.pop("config", None)
    if config is not None:
        if overrides:
            raise TrackerError(f"pass either config= or overrides, not both (got {sorted(overrides)})")
        return SGDViT(config)
    return SGDViT(make_config(variant, **overrides))
