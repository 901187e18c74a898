"""Strict training configuration: YAML values only, every key known, every value in its stated range.

Errors (`TrainConfigError`) name the key path, the value and the allowed range or choices.
"""
from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import yaml

from tracker.checks import check_choice, check_number
from tracker.config import SGDViTTrackerConfig, TrackerConfigError
from tracker.types import TrackerError


class TrainConfigError(TrackerError, ValueError):
    """A training config key is unknown, missing or out of range."""


@dataclass(frozen=True)
class AugConfig:
    """One branch's augmentation."""

    shift_px: float = 4.0  # max crop shift in 511-image pixels [0, 128]
    scale: float = 0.05  # max relative scale change [0, 0.5]
    blur: float = 0.0  # blur probability [0, 1]
    flip: float = 0.0  # horizontal flip probability [0, 1]
    color: float = 1.0  # PCA colour-offset probability [0, 1]


@dataclass(frozen=True)
class DatasetConfig:
    """One training source."""

    kind: str = "otb"  # otb | corpus | pseudo | got10k | crop511 | synthetic
    path: str = ""  # folder (otb, corpus of videos, got10k, crop511 image root) or pseudo-label json; relative to the config file
    anno: str = ""  # crop511 json index; relative to the config file
    weight: float = 1.0  # sampling weight [0, 1e6]
    frame_range: int = 100  # search frame within +-frame_range of the template [0, 10000]
    n_scenes: int = 12  # synthetic: distinct procedural scenes [1, 1000]
    name: str = ""  # label in logs (default: kind)
    exclude: tuple[str, ...] = ()  # otb / corpus / got10k: sequence (video) folder names left out (held back for validation)


@dataclass(frozen=True)
class DataConfig:
    """Pair sampling."""

    datasets: tuple[DatasetConfig, ...] = ()
    pairs_per_epoch: int = 600000  # pairs per epoch over all ranks [1, 1e8]
    min_box_px: float = 4.0  # frames whose box is smaller (w or h, px) are skipped [0, 1000]
    neg_prob: float = 0.05  # negative-pair probability [0, 1]
    gray_prob: float = 0.0  # grey-pair probability [0, 1]
    template_aug: AugConfig = AugConfig()
    search_aug: AugConfig = AugConfig(shift_px=64.0, scale=0.18, blur=0.2, flip=0.0, color=1.0)
    workers: int = 0  # DataLoader worker processes [0, 64]
    # "reference": a negative pair keeps the labels of a positive one (the authors' code); "background": every
    # sampled cell is background, no centre target and no box loss (what a negative pair means)
    negative_labels: str = "reference"
    image_cache_mb: int = 0  # decoded training images kept in memory (per process); 0 = read every time [0, 65536]
    # true = the reference: soft-map cells exactly on the threshold keep the raw d^2 (16-64) as cls2 target and IoU
    # weight (SGDVIT_FACTS s.7); false: 0 there (a cls2 target above 1 makes the BCE unbounded below)
    label_threshold_quirk: bool = True


@dataclass(frozen=True)
class OptimConfig:
    """SGD, schedule, backbone freezing, clipping."""

    epochs: int = 100  # [1, 10000]
    batch_size: int = 2  # per process [1, 4096]
    base_lr: float = 0.005  # grader peak learning rate [1e-7, 10]
    backbone_lr_mult: float = 0.1  # backbone lr = base * mult [0, 10]
    momentum: float = 0.9  # [0, 1]
    weight_decay: float = 1e-4  # [0, 1]
    grad_clip: float = 10.0  # max grad norm; 0 = off [0, 1e6]
    warmup_epochs: float = 5.0  # [0, 10000]
    warmup_start: float = 0.005  # schedule multiplier at epoch 0 [1e-9, 10]
    schedule_peak: float = 0.01  # multiplier at the end of warm-up [1e-9, 10]
    schedule_end: float = 1e-4  # multiplier at the last epoch [1e-12, 10]
    per_step_schedule: bool = False  # interpolate the schedule within epochs
    backbone_train_epoch: int = 10  # epoch from which backbone_train_layers train (0 = from the start) [0, 10000]
    backbone_train_layers: tuple[int, ...] = (3, 4, 5)  # backbone layers (1..5) trained from then on
    backbone_bn_frozen: bool = False  # trained backbone layers keep BatchNorm statistics fixed (eval mode)
    max_loss: float = 1e4  # a step with loss above this (or non-finite) is skipped [1, 1e12]
    loc_l1_weight: float = 0.0  # extra L1 on the encoded loc (not in the reference; keeps it trainable) [0, 100]
    log_size_weight: float = 0.0  # |log| size error of the decoded box (not in the reference; the box's size) [0, 100]
    max_steps: int = 0  # stop after this many optimizer steps in total; 0 = no limit [0, 1e9]
    max_wall_s: float = 0.0  # stop (checkpointed) after this many seconds of this process; 0 = no limit [0, 1e7]


@dataclass(frozen=True)
class ValidationConfig:
    """Periodic OPE validation; the best checkpoint by mean success AUC is kept."""

    sequences: str = ""  # OTB-style folder of sequences or a corpus of videos; "" = none; relative to the config file
    every_epochs: int = 1  # [1, 10000]
    max_frames: int = 0  # frames per sequence (0 = all) [0, 1e6]
    synthetic_sequences: int = 0  # seeded synthetic sequences (tracker.synthetic) [0, 1000]
    synthetic_frames: int = 60  # frames per synthetic sequence [2, 10000]
    precision: str = "fp32"  # fp32 | bf16
    include: tuple[str, ...] = ()  # only these sequence folder names of `sequences`; () = all
    # tracking-step hyper-parameters for validation (tracker.config.SGDViTTrackerConfig keys); {} = defaults
    postprocess: dict = field(default_factory=dict)


@dataclass(frozen=True)
class DistillConfig:
    """NanoTrack v2 as a teacher (tracker.train.distill): its score map and boxes beside the ground truth."""

    teacher: str = ""  # nanotrackv2.pth; "" = no teacher; relative to the config file
    map_weight: float = 1.0  # BCE of the student's cls1 foreground probability against the teacher's map [0, 100]
    box_weight: float = 1.0  # 1 - IoU of the student's boxes against the teacher's, per cell [0, 100]
    agree_iou: float = 0.6  # positive pairs: the teacher's box counts only when it overlaps the GT this much [0, 1]


@dataclass(frozen=True)
class TrainConfig:
    """A whole training run."""

    run_dir: str = "runs/train"  # outputs; relative to the current directory
    seed: int = 123456  # [0, 2**31-1]
    variant: str = "reference"  # reference | mobile | tiny
    # mobile: NanoTrack v2's nanotrackv2.pth, whose backbone weights start the MobileNetV3 (relative to the config)
    backbone_init: str = ""
    precision: str = "auto"  # auto (bf16 on CPU with bf16 support, AMP on CUDA) | fp32 | bf16 | amp
    threads: int = 0  # torch.set_num_threads per process; 0 = leave [0, 1024]
    checkpoint_every_steps: int = 0  # extra mid-epoch checkpoints; 0 = per epoch only [0, 1e9]
    loc_init_px: float = 24.0  # from scratch: initial half-size of every cell's box, px; 0 = plain init [0, 143]
    geometric_attention_init: bool = False  # from scratch: the first attention starts as a geometric read-out
    init: str = ""  # start from these weights (project .safetensors); relative to the config file
    data: DataConfig = DataConfig()
    optim: OptimConfig = OptimConfig()
    validation: ValidationConfig = ValidationConfig()
    distill: DistillConfig = DistillConfig()


RANGES: dict[str, tuple[float, float]] = {
    "AugConfig.shift_px": (0, 128), "AugConfig.scale": (0, 0.5), "AugConfig.blur": (0, 1),
    "AugConfig.flip": (0, 1), "AugConfig.color": (0, 1),
    "DatasetConfig.weight": (0, 1e6), "DatasetConfig.frame_range": (0, 10000), "DatasetConfig.n_scenes": (1, 1000),
    "DataConfig.pairs_per_epoch": (1, 1e8), "DataConfig.min_box_px": (0, 1000), "DataConfig.neg_prob": (0, 1),
    "DataConfig.gray_prob": (0, 1), "DataConfig.workers": (0, 64),
    "OptimConfig.epochs": (1, 10000), "OptimConfig.batch_size": (1, 4096), "OptimConfig.base_lr": (1e-7, 10),
    "OptimConfig.backbone_lr_mult": (0, 10), "OptimConfig.momentum": (0, 1), "OptimConfig.weight_decay": (0, 1),
    "OptimConfig.grad_clip": (0, 1e6), "OptimConfig.warmup_epochs": (0, 10000),
    "OptimConfig.warmup_start": (1e-9, 10), "OptimConfig.schedule_peak": (1e-9, 10),
    "OptimConfig.schedule_end": (1e-12, 10), "OptimConfig.backbone_train_epoch": (0, 10000),
    "OptimConfig.max_loss": (1, 1e12), "OptimConfig.max_steps": (0, 1e9), "OptimConfig.max_wall_s": (0, 1e7), "OptimConfig.loc_l1_weight": (0, 100),
    "OptimConfig.log_size_weight": (0, 100),
    "ValidationConfig.every_epochs": (1, 10000), "ValidationConfig.max_frames": (0, 1e6),
    "ValidationConfig.synthetic_sequences": (0, 1000), "ValidationConfig.synthetic_frames": (2, 10000),
    "TrainConfig.seed": (0, 2**31 - 1), "TrainConfig.loc_init_px": (0, 143), "TrainConfig.threads": (0, 1024),
    "TrainConfig.checkpoint_every_steps": (0, 1e9), "DataConfig.image_cache_mb": (0, 65536),
    "DistillConfig.map_weight": (0, 100), "DistillConfig.box_weight": (0, 100), "DistillConfig.agree_iou": (0, 1),
}
CHOICES: dict[str, tuple[str, ...]] = {
    "DatasetConfig.kind": ("otb", "corpus", "pseudo", "got10k", "crop511", "synthetic"),
    "TrainConfig.variant": ("reference", "mobile", "tiny"),
    "DataConfig.negative_labels": ("reference", "background"),
    "TrainConfig.precision": ("auto", "fp32", "bf16", "amp"),
    "ValidationConfig.precision": ("fp32", "bf16"),
}


NAME_LISTS = frozenset({"DatasetConfig.exclude", "ValidationConfig.include"})


def _build(cls: type, raw: Any, path: str) -> Any:
    if raw is None:
        raw = {}
    if not isinstance(raw, dict):
        raise TrainConfigError(f"{path or 'config'}: expected a mapping of keys, got {type(raw).__name__}: {raw!r}")
    fields = {f.name: f for f in dataclasses.fields(cls)}
    unknown = sorted(set(raw) - set(fields))
    if unknown:
        raise TrainConfigError(f"unknown key {path + '.' if path else ''}{unknown[0]} (allowed: {sorted(fields)})")
    values = {}
    for name in fields:
        key = f"{path}.{name}" if path else name
        if name not in raw:
            continue
        value = raw[name]
        default = getattr(cls(), name)
        values[name] = _coerce(cls.__name__, name, key, value, default)
    return cls(**values)


def _coerce(owner: str, name: str, key: str, value: Any, default: Any) -> Any:
    rule = f"{owner}.{name}"
    if dataclasses.is_dataclass(default):
        return _build(type(default), value, key)
    if name == "datasets":
        if not isinstance(value, list):
            raise TrainConfigError(f"{key}={value!r} is not allowed; allowed a list of datasets")
        return tuple(_build(DatasetConfig, item, f"{key}[{i}]") for i, item in enumerate(value))
    if isinstance(default, bool):
        check_choice(key, value, (True, False), TrainConfigError)
        return value
    if rule == "ValidationConfig.postprocess":
        if not isinstance(value, dict):
            raise TrainConfigError(f"{key}={value!r} is not allowed; allowed a mapping of tracking hyper-parameters")
        try:
            SGDViTTrackerConfig.from_kwargs(**value)
        except TrackerConfigError as exc:
            raise TrainConfigError(f"{key}: {exc}") from exc
        return dict(value)
    if isinstance(default, tuple) and rule in NAME_LISTS:
        if not isinstance(value, list) or not all(isinstance(v, str) and v for v in value):
            raise TrainConfigError(f"{key}={value!r} is not allowed; allowed a list of sequence folder names")
        return tuple(value)
    if isinstance(default, tuple):  # backbone_train_layers
        if not isinstance(value, list):
            raise TrainConfigError(f"{key}={value!r} is not allowed; allowed a list of backbone layers in 1..5")
        return tuple(check_number(f"{key}[{i}]", v, 1, 5, TrainConfigError, integer=True) for i, v in enumerate(value))
    if isinstance(default, (int, float)):  # every number has its range in RANGES
        return type(default)(check_number(key, value, *RANGES[rule], TrainConfigError, integer=isinstance(default, int)))
    if isinstance(default, str):
        if rule in CHOICES:
            check_choice(key, value, CHOICES[rule], TrainConfigError)
        elif not isinstance(value, str):
            raise TrainConfigError(f"{key}={value!r} is not allowed; allowed a string")
        return value
    raise TrainConfigError(f"{key}: unsupported value {value!r}")  # pragma: no cover


def config_from_dict(raw: dict, base_dir: Path | None = None) -> TrainConfig:
    """Validate a parsed config; relative dataset / validation / init paths resolve against `base_dir`."""
    cfg = _build(TrainConfig, raw, "")
    if base_dir is not None:
        def rel(p: str) -> str:
            return str((base_dir / p).resolve()) if p and not Path(p).is_absolute() else p
        datasets = tuple(dataclasses.replace(d, path=rel(d.path), anno=rel(d.anno)) for d in cfg.data.datasets)
        cfg = dataclasses.replace(
            cfg, init=rel(cfg.init), backbone_init=rel(cfg.backbone_init), data=dataclasses.replace(cfg.data, datasets=datasets),
            distill=dataclasses.replace(cfg.distill, teacher=rel(cfg.distill.teacher)),
            validation=dataclasses.replace(cfg.validation, sequences=rel(cfg.validation.sequences)))
    for i, d in enumerate(cfg.data.datasets):
        if d.kind != "synthetic" and not d.path:
            raise TrainConfigError(f"data.datasets[{i}].path is required for kind {d.kind!r}")
        if d.kind == "crop511" and not d.anno:
            raise TrainConfigError(f"data.datasets[{i}].anno (the json index) is required for kind 'crop511'")
    if not cfg.data.datasets:
        raise TrainConfigError("data.datasets is empty: configure at least one training source")
    if cfg.backbone_init and cfg.variant != "mobile":
        raise TrainConfigError(f"backbone_init is for variant 'mobile' (NanoTrack's backbone); variant is "
                               f"{cfg.variant!r}")
    return cfg


def load_config(path: str | Path) -> TrainConfig:
    """Read and validate a YAML training config."""
    path = Path(path)
    if not path.is_file():
        raise TrainConfigError(f"training config not found: {path}")
    try:
        raw = yaml.safe_load(path.read_text()) or {}
    except yaml.YAMLError as exc:
        raise TrainConfigError(f"{path}: invalid YAML: {exc}") from exc
    return config_from_dict(raw, base_dir=path.resolve().parent)


def to_dict(cfg: Any) -> Any:
    """Plain dict (lists for tuples) for writing the resolved config next to the logs."""
    if dataclasses.is_dataclass(cfg):
        return {f.name: to_dict(getattr(cfg, f.name)) for f in dataclasses.fields(cfg)}
    if isinstance(cfg, tuple):
        return [to_dict(v) for v in cfg]
    return cfg


