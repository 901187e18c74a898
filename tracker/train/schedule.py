"""Learning-rate schedule of the reference: warm-up "step" then log-space decay, as a multiplier per group.

The multiplier runs warmup_start -> peak geometrically over the warm-up, then peak -> end in log space; each
parameter group's lr = multiplier * group_initial_lr / peak (so the grader peaks at base_lr). `per_step`
interpolates inside an epoch (useful when epochs are few); off reproduces the reference's per-epoch steps.
"""
from __future__ import annotations

import math
from dataclasses import dataclass


@dataclass(frozen=True)
class ScheduleConfig:
    """Shape of the multiplier (reference: 5 warm-up epochs 0.005 -> 0.01, then 0.01 -> 1e-4)."""

    epochs: int = 100  # total epochs of the schedule
    warmup_epochs: float = 5.0
    warmup_start: float = 0.005
    peak: float = 0.01
    end: float = 1e-4
    per_step: bool = False


def multiplier(cfg: ScheduleConfig, epoch: float) -> float:
    """Schedule value at a (fractional) epoch counted from 0."""
    e = epoch if cfg.per_step else math.floor(epoch)
    if cfg.warmup_epochs > 0 and e < cfg.warmup_epochs:
        return cfg.warmup_start * (cfg.peak / cfg.warmup_start) ** (e / cfg.warmup_epochs)
    decay_epochs = cfg.epochs - cfg.warmup_epochs
    if decay_epochs <= 1:
        return cfg.peak
    # log-space from peak (first decay epoch) to end: the last epoch's value (per epoch, as the reference)
    # or the very end of training (per step)
    span = decay_epochs if cfg.per_step else decay_epochs - 1
    t = min(max((e - cfg.warmup_epochs) / span, 0.0), 1.0)
    return 10 ** (math.log10(cfg.peak) + t * (math.log10(cfg.end) - math.log10(cfg.peak)))


def group_lr(cfg: ScheduleConfig, epoch: float, initial_lr: float) -> float:
    """One parameter group's learning rate."""
    return multiplier(cfg, epoch) * initial_lr / cfg.peak
