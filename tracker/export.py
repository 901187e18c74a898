"""`followme export --onnx OUT.onnx`: the SGDViT per-frame path (and its template step) as ONNX models.

OUT.onnx takes the search crop and the cached template tensors; OUT.template.onnx computes those from the
template crop. Both take raw BGR float32 0..255 in NCHW, batch 1, like the torch model.
"""
from __future__ import annotations

import argparse
import logging
import warnings
from pathlib import Path
from typing import Any

import torch
from torch import nn

from tracker import checkpoint as ckpt
from tracker.inference import DEFAULT_WEIGHTS
from tracker.model import build_sgdvit
from tracker.model.config import VARIANTS
from tracker.model.inference import build_twin
from tracker.model.sgdvit import SGDViT, TemplateFeatures
from tracker.types import TrackerError

log = logging.getLogger(__name__)

FRAME_INPUTS = ("x", "template_kernel", "template_key", "template_value")
FRAME_OUTPUTS = ("loc", "cls1", "cls2")
TEMPLATE_OUTPUTS = ("template_kernel", "template_key", "template_value")
OPSET = 17


class PerFrameGraph(nn.Module):
    """(x, kernel, key, value) -> (loc, cls1, cls2), on a BatchNorm-folded fp32 copy of the model."""

    def __init__(self, model: SGDViT) -> None:
        super().__init__()
        self.net = build_twin(model, torch.float32, pack_weights=False)

    def forward(self, x: torch.Tensor, kernel: torch.Tensor, key: torch.Tensor, value: torch.Tensor
                ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        out = self.net._track(TemplateFeatures(kernel, kernel, key, value), x, False, None)
        return out["loc"], out["cls1"], out["cls2"]


class TemplateGraph(nn.Module):
    """z -> (kernel, key, value): the cached template tensors of the per-frame graph."""

    def __init__(self, model: SGDViT) -> None:
        super().__init__()
        self.net = build_twin(model, torch.float32, pack_weights=False)

    def forward(self, z: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        tf = self.net.template_features(z)
        return tf.kernel, tf.key, tf.value


def per_frame_inputs(template: TemplateFeatures, x: torch.Tensor) -> dict[str, torch.Tensor]:
    """The named inputs of the per-frame ONNX graph for a cached template and a search crop."""
    tensors = (x, template.kernel, template.key, template.value)
    return {name: t.detach().float().contiguous() for name, t in zip(FRAME_INPUTS, tensors)}


def _export(module: nn.Module, args: tuple[torch.Tensor, ...], path: Path, inputs: tuple[str, ...],
            outputs: tuple[str, ...]) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    with torch.no_grad(), warnings.catch_warnings():
        warnings.simplefilter("ignore")  # the TorchScript exporter warns about traced shape arithmetic
        torch.onnx.export(module.eval(), args, str(path), input_names=list(inputs), output_names=list(outputs),
                          opset_version=OPSET, dynamo=False, do_constant_folding=True)
    return path


def export_per_frame(model: SGDViT, path: str | Path) -> Path:
    """Write the per-frame graph (search crop + cached template -> loc, cls1, cls2) to `path`."""
    model = model.eval()
    g = torch.Generator().manual_seed(0)
    z = torch.rand(1, 3, 127, 127, generator=g) * 255
    x = torch.rand(1, 3, 287, 287, generator=g) * 255
    with torch.no_grad():
        template = model.template_features(z)
    feeds = per_frame_inputs(template, x)
    return _export(PerFrameGraph(model), tuple(feeds.values()), Path(path), FRAME_INPUTS, FRAME_OUTPUTS)


def export_template(model: SGDViT, path: str | Path) -> Path:
    """Write the template graph (template crop -> kernel, key, value) to `path`."""
    z = torch.rand(1, 3, 127, 127, generator=torch.Generator().manual_seed(0)) * 255
    return _export(TemplateGraph(model.eval()), (z,), Path(path), ("z",), TEMPLATE_OUTPUTS)


def _load(checkpoint: str | None, variant: str) -> SGDViT:
    if checkpoint is None:
        log.warning("no --checkpoint given: exporting randomly initialised %s weights", variant)
        return build_sgdvit(variant).eval()
    if checkpoint.endswith((".pth", ".pt")):
        return ckpt.load_official(checkpoint)
    return ckpt.load(checkpoint)


def main(argv: list[str]) -> int:
    """Entry point of `followme export --onnx OUT.onnx [--checkpoint F]`."""
    parser = argparse.ArgumentParser(prog="followme export", description=__doc__.splitlines()[0])
    parser.add_argument("--onnx", required=True, help="output path of the per-frame ONNX model")
    parser.add_argument("--checkpoint", help="project .safetensors or official .pth (default: the shipped "
                                             "weights if present, else random weights with a warning)")
    parser.add_argument("--variant", choices=VARIANTS, default="reference",
                        help="architecture preset when no checkpoint is given")
    parser.add_argument("--no-template", action="store_true", help="do not write OUT.template.onnx")
    args = parser.parse_args(argv)
    checkpoint = args.checkpoint
    if checkpoint is None:
        default = _default_weights()
        if default is not None:
            checkpoint = str(default)
    try:
        model = _load(checkpoint, args.variant)
        out = export_per_frame(model, args.onnx)
        written: list[Any] = [out]
        if not args.no_template:
            written.append(export_template(model, template_path(out)))
    except TrackerError as exc:
        log.error("%s", exc)
        return 1
    for path in written:
        print(f"wrote {path} ({Path(path).stat().st_size / 1e6:.1f} MB)")
    return 0


def template_path(frame_path: str | Path) -> Path:
    """OUT.onnx -> OUT.template.onnx."""
    frame_path = Path(frame_path)
    return frame_path.with_name(frame_path.stem + ".template" + frame_path.suffix)


def _default_weights() -> Path | None:
    path = Path(DEFAULT_WEIGHTS)
    return path if path.is_file() else None
