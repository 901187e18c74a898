"""SGDViT weights on disk: the authors' released checkpoint (through a key-mapping table) and the project's
own safetensors checkpoints, which carry the architecture name and model config in their metadata.

Every load is strict: a missing key, an unexpected key or a wrong shape raises `TrackerError` naming them.
"""
from __future__ import annotations

import json
import logging
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import torch

from tracker.model import SGDViT, SGDViTConfig, build_sgdvit
from tracker.model.config import ModelConfigError
from tracker.model.sgdvit import ARCHITECTURE
from tracker.types import TrackerError, raise_key_problems, state_problems

log = logging.getLogger(__name__)

FORMAT_VERSION = "1"

# official module prefix -> our module prefix (leaves such as weight / running_mean follow unchanged)
_FIXED_TABLE: list[tuple[str, str]] = [
    *[(f"backbone.layer{i}.0", f"backbone.layer{i}.conv") for i in range(1, 6)],
    *[(f"backbone.layer{i}.1", f"backbone.layer{i}.bn") for i in range(1, 6)],
    ("grader.mask.layer1", "adaption_embedding.coarse_embed.conv"),
    ("grader.mask.layer2", "adaption_embedding.coarse_embed.bn"),
]
_CONV_BN_TABLE: list[tuple[str, str]] = [  # Conv+BN+ReLU units: official .0 / .1 -> our .conv / .bn
    ("grader.layer2.layer1", "saliency_mining.adjust1"),
    ("grader.layer2.layer2", "saliency_mining.adjust2"),
    ("grader.layer2.layer3", "saliency_mining.channel_fusion.conv1"),
    ("grader.layer2.layer7", "saliency_mining.channel_fusion.conv2"),
    ("grader.layer2.layer8", "saliency_mining.channel_fusion.conv3"),
    ("grader.layer2.layer4", "saliency_mining.channel_fusion.deconv"),
    ("grader.layer2.layer5", "saliency_mining.saliency_map_head"),
    ("grader.layer2.layer6", "saliency_mining.saliency_feature_head"),
    ("grader.layer2.layer9", "adjustment_sampling.conv1"),
    ("grader.layer2.layer10", "adjustment_sampling.conv2"),
    ("grader.layer2.layer11", "adjustment_sampling.conv3"),
    ("grader.layer2.layer12", "adjustment_sampling.deconv"),
]
_MODULE_TABLE: list[tuple[str, str]] = [
    ("grader.layer2.layer", "adjustment_sampling.reduce"),
    ("grader.layer2.mlp.fc1", "saliency_mining.spatial_fusion.fc1"),
    ("grader.layer2.mlp.fc2", "saliency_mining.spatial_fusion.fc2"),
    ("grader.layer3.layer.multihead_attn", "filtering_transformer.attention"),
    ("grader.layer3.layer.linear1", "filtering_transformer.ffn.linear1"),
    ("grader.layer3.layer.linear2", "filtering_transformer.ffn.linear2"),
    *[(f"grader.layer3.layer.norm{i}", f"filtering_transformer.norm{i}") for i in (1, 2, 3)],
    ("grader.layer3.row_embed", "filtering_transformer.position.row_embed"),
    ("grader.layer3.col_embed", "filtering_transformer.position.col_embed"),
    ("grader.cls1", "heads.cls1"),
    ("grader.cls2", "heads.cls2"),
]


def official_key_table(config: SGDViTConfig | None = None) -> dict[str, str]:
    """Official module prefix -> ours, for a model with `config`'s tower depth (reference: 5)."""
    depth = (config or SGDViTConfig()).head_depth
    table = dict(_FIXED_TABLE)
    for official, ours in _CONV_BN_TABLE:
        table[f"{official}.0"] = f"{ours}.conv"
        table[f"{official}.1"] = f"{ours}.bn"
    table.update(_MODULE_TABLE)
    for tower, ours in (("convloc", "heads.loc_tower"), ("convcls", "heads.cls_tower")):
        for k in range(depth + 1):
            table[f"grader.{tower}.{3 * k}"] = f"{ours}.blocks.{k}.conv"
            table[f"grader.{tower}.{3 * k + 1}"] = f"{ours}.blocks.{k}.norm"
    table[f"grader.convloc.{3 * (depth + 1)}"] = "heads.loc_out"
    return table


def official_to_ours(key: str, table: Mapping[str, str]) -> str | None:
    """Map one official state_dict key to ours by its longest matching module prefix (None if unmapped)."""
    best = None
    for official in table:
        if key.startswith(official + ".") and (best is None or len(official) > len(best)):
            best = official
    if best is None:
        return None
    return table[best] + key[len(best):]


def ours_to_official(model: SGDViT) -> dict[str, str]:
    """Our state_dict key -> official key (inverse of the table, over the model's keys)."""
    inverse = {v: k for k, v in official_key_table(model.config).items()}
    out = {}
    for key in model.state_dict():
        best = None
        for ours in inverse:
            if key.startswith(ours + ".") and (best is None or len(ours) > len(best)):
                best = ours
        if best is not None:
            out[key] = inverse[best] + key[len(best):]
    return out


def official_state_dict(model: SGDViT) -> dict[str, torch.Tensor]:
    """The model's weights under the official names and layout (what the authors' checkpoint holds)."""
    names = ours_to_official(model)
    return {names[k]: v for k, v in model.state_dict().items() if k in names}


def _shape(t: torch.Tensor) -> list[int]:
    return list(t.shape)


def load_official_state_dict(model: SGDViT, state: Mapping[str, Any]) -> None:
    """Load an official-layout state dict into `model`, strictly (every key and shape must match)."""
    table = official_key_table(model.config)
    ours = model.state_dict()
    mapped: dict[str, torch.Tensor] = {}
    source_of: dict[str, str] = {}
    problems: list[str] = []
    for raw_key, value in state.items():
        key = raw_key.removeprefix("module.")
        if not isinstance(value, torch.Tensor):
            problems.append(f"key {key!r}: not a tensor ({type(value).__name__})")
            continue
        target = official_to_ours(key, table)
        if target is None or target not in ours:
            problems.append(f"unexpected key {key!r} with shape {_shape(value)}: the model has no such entry")
            continue
        if target in mapped:
            problems.append(f"key {key!r} maps to {target!r}, already filled by {source_of[target]!r}")
            continue
        if tuple(value.shape) != tuple(ours[target].shape):
            problems.append(f"key {key!r}: checkpoint shape {_shape(value)} != model shape "
                            f"{_shape(ours[target])}")
            continue
        mapped[target] = value
        source_of[target] = key
    official_names = ours_to_official(model)
    for target, tensor in ours.items():
        if target not in mapped:
            name = official_names.get(target, target)
            problems.append(f"missing key {name!r}: model shape {_shape(tensor)}, checkpoint shape absent")
    raise_key_problems("official checkpoint does not match the SGDViT layout", problems)
    converted = {k: v.to(dtype=ours[k].dtype) for k, v in mapped.items()}
    model.load_state_dict(converted, strict=True)


def load_official(path: str | Path, window_mode: str = "reference") -> SGDViT:
    """Read the authors' released checkpoint ({'state_dict': ...}, keys maybe prefixed 'module.').

    The official weights were trained with the reference window selection, so that is the default.
    """
    path = Path(path)
    if not path.is_file():
        raise TrackerError(f"official checkpoint not found: {path}")
    try:
        blob = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as exc:  # torch raises many types for a non-checkpoint file
        raise TrackerError(f"cannot read official checkpoint {path}: {exc}") from exc
    state = blob.get("state_dict", blob) if isinstance(blob, dict) else None
    if not isinstance(state, dict):
        raise TrackerError(f"{path}: expected a dict with a 'state_dict' (or a state dict); "
                           f"received {type(blob).__name__}")
    model = build_sgdvit("reference", window_mode=window_mode)
    load_official_state_dict(model, state)
    log.info("loaded official SGDViT weights from %s (%d entries, window_mode=%s)", path, len(state),
             window_mode)
    return model.eval()


# -- project checkpoints (safetensors) ---------------------------------------------------------------------------
def save(model: SGDViT, path: str | Path, extra_meta: dict | None = None,
         dtype: torch.dtype | None = None) -> Path:
    """Write weights + architecture + config to a safetensors file; `dtype` (e.g. torch.float16) casts floats."""
    from safetensors.torch import save_file

    if not isinstance(model, SGDViT):
        raise TrackerError(f"save: expected an SGDViT model; received {type(model).__name__}")
    if dtype is not None and not dtype.is_floating_point:
        raise TrackerError(f"save: dtype must be a floating type; received {dtype}")
    tensors = {}
    for key, value in model.state_dict().items():
        value = value.detach().cpu()
        if dtype is not None and value.is_floating_point():
            value = value.to(dtype)
        tensors[key] = value.contiguous().clone()
    metadata = {
        "architecture": ARCHITECTURE,
        "format_version": FORMAT_VERSION,
        "config": json.dumps(model.config.to_dict(), sort_keys=True),
        "extra": json.dumps(extra_meta or {}, sort_keys=True, default=str),
    }
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    save_file(tensors, str(path), metadata=metadata)
    log.info("saved SGDViT (%s) checkpoint to %s", model.config.variant, path)
    return path


def read_metadata(path: str | Path) -> dict[str, Any]:
    """The checkpoint's metadata: architecture, format_version, config (dict) and extra (dict)."""
    from safetensors import safe_open

    path = Path(path)
    if not path.is_file():
        raise TrackerError(f"checkpoint not found: {path}")
    try:
        with safe_open(str(path), framework="pt") as handle:
            raw = handle.metadata() or {}
    except Exception as exc:  # safetensors raises its own error types for a non-safetensors file
        raise TrackerError(f"{path} is not a safetensors checkpoint: {exc}") from exc
    arch = raw.get("architecture")
    if arch != ARCHITECTURE:
        raise TrackerError(f"{path}: checkpoint architecture is {arch!r}; expected {ARCHITECTURE!r}")
    try:
        config = json.loads(raw["config"])
        extra = json.loads(raw.get("extra", "{}"))
    except (KeyError, json.JSONDecodeError) as exc:
        raise TrackerError(f"{path}: checkpoint metadata has no valid model config ({exc})") from exc
    return {"architecture": arch, "format_version": raw.get("format_version"), "config": config,
            "extra": extra}


def load(path: str | Path, map_location: str | torch.device = "cpu", variant: str | None = None) -> SGDViT:
    """Rebuild the model from a project checkpoint and load its weights strictly (returned in eval mode).

    `variant`, when given, must match the checkpoint's ("reference" / "tiny").
    """
    from safetensors.torch import load_file

    meta = read_metadata(path)
    try:
        config = SGDViTConfig.from_dict(meta["config"])
    except (ModelConfigError, TypeError) as exc:
        raise TrackerError(f"{path}: checkpoint config is not valid for this code: {exc}") from exc
    if variant is not None and config.variant != variant:
        raise TrackerError(f"{path}: checkpoint variant is {config.variant!r}; expected {variant!r}")
    model = build_sgdvit(config=config)
    state = load_file(str(path), device=str(map_location))
    load_state_strict(model, state, source=str(path))
    tracking = meta["extra"].get("tracking") if isinstance(meta["extra"], dict) else None
    # tracking-step hyper-parameters chosen for these weights (on validation data); SGDViTTracker's defaults
    model.tracking_defaults = dict(tracking) if isinstance(tracking, dict) else {}
    return model.to(map_location).eval()


def load_state_strict(model: SGDViT, state: Mapping[str, torch.Tensor], source: str = "state dict") -> None:
    """load_state_dict with our own strict check whose errors name key and both shapes; casts dtypes."""
    ours = model.state_dict()
    problems = state_problems(dict(state), ours)
    raise_key_problems(f"{source} does not match the model ({model.config.variant})", problems)
    model.load_state_dict({k: v.to(ours[k].dtype) for k, v in state.items()}, strict=True)
