"""Hyper-parameters of the SGDViT tracking step (pre- and post-processing), with the reference values as defaults.

Strict: unknown keys and out-of-range values raise `TrackerConfigError` naming the key, value and allowed range.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, fields
from typing import Any

from tracker.checks import check_number
from tracker.types import TrackerError


class TrackerConfigError(TrackerError):
    """A tracker hyper-parameter is unknown or out of range."""


# key -> (low, high) allowed range, inclusive
_RANGES: dict[str, tuple[float, float]] = {
    "context_amount": (0.0, 4.0),
    "penalty_k": (0.0, 10.0),
    "window_influence": (0.0, 1.0),
    "lr": (0.0, 1.0),
    "cls1_weight": (0.0, 10.0),
    "cls2_weight": (0.0, 10.0),
    "min_size_px": (1.0, 1000.0),
    "large_target_frac": (0.0, 1.0),
    "verify_low": (-1.0, 1.0),
    "verify_high": (-1.0, 1.0),
    "verify_slack_cells": (0, 3),
    "size_calibration": (0.0, 1.0),
}
_INTEGERS = frozenset({"verify_slack_cells"})


@dataclass(frozen=True)
class SGDViTTrackerConfig:
    """SGDViT tracker hyper-parameters (reference yaml values; facts section 4)."""

    context_amount: float = 0.5  # template/search context around the box, fraction of (w + h)
    penalty_k: float = 0.08  # scale/ratio-change penalty strength (TRACK.PENALTY_K)
    window_influence: float = 0.45  # weight of the cosine (Hanning) window in the final score map
    lr: float = 0.32  # size learning rate, multiplied by penalty * score of the chosen cell (TRACK.LR)
    cls1_weight: float = 1.0  # weight of softmax(cls1) foreground probability in the fused score (w2)
    cls2_weight: float = 1.0  # weight of the raw cls2 logit in the fused score (w3)
    min_size_px: float = 10.0  # lower clip of the tracked box's width and height
    large_target_frac: float = 0.5  # above this fraction of the image area the initial crop size is kept
    # Template-check gate on the reported score (not in the reference; off while verify_high <= verify_low):
    # score = confidence * clip((verification - verify_low) / (verify_high - verify_low), 0, 1), so a box that
    # no longer looks like the selected target reports a low score however sure the heads are.
    verify_low: float = -1.0
    verify_high: float = -1.0
    # the template check (TrackResult.verification) is the best over the window shifted by up to this many feature
    # cells: the box centre falls between the stride-8 cells, and without slack the check flickered 0.74-0.92
    # frame to frame on a steady target as the rounding flipped (docs/module_notes.md, app.pipeline.reacquire)
    verify_slack_cells: int = 1
    # Not in the reference (0 = off): the regression head's size error on the first frame, where the box is known
    # (the head run on that frame, around the selected box), divided out of its later sizes to this power. A head
    # that reads a target 10 % large reads it so from the start; without this the tracked box settles there.
    size_calibration: float = 0.0

    def __post_init__(self) -> None:
        for f in fields(self):
            check_number(f.name, getattr(self, f.name), *_RANGES[f.name], TrackerConfigError,
                         integer=f.name in _INTEGERS)

    @classmethod
    def from_kwargs(cls, **kwargs: Any) -> SGDViTTrackerConfig:
        known = {f.name for f in fields(cls)}
        unknown = sorted(set(kwargs) - known)
        if unknown:
            raise TrackerConfigError(
                f"unknown SGDViT tracker hyper-parameters {unknown}; allowed: {sorted(known)}"
            )
        return cls(**kwargs)

    @property
    def verify_gate(self) -> bool:
        return self.verify_high > self.verify_low

    def to_dict(self) -> dict[str, float | int]:
        return asdict(self)
