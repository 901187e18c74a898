"""Evaluation only: the synthetic world's ground truth posing as a tracker (`tracker.name: oracle`,
`demo --tracker oracle`), so that a run measures the pipeline and the controller rather than the network.

It needs each frame's truth (app.world.scene renders it), so it only works on the synthetic world; the pre-flight
refuses it elsewhere. Never a tracker for a real vehicle.
"""
from __future__ import annotations

import numpy as np

from tracker.types import BoxXYWH, TrackResult


class OracleTracker:
    """Reports the world's target box of each frame (shown to it first through `observe_truth`)."""

    name = "oracle"

    def __init__(self) -> None:
        self._truth: list[float] | None = None
        self._index = 0

    def observe_truth(self, truth: dict | None) -> None:
        self._truth = None if truth is None else truth.get("box")

    def initialize(self, frame_bgr: np.ndarray, box_xywh: BoxXYWH | tuple[float, float, float, float]) -> None:
        self._index = 0

    def track(self, frame_bgr: np.ndarray, timestamp_s: float | None = None) -> TrackResult:
        self._index += 1
        if self._truth is None:
            return TrackResult(None, 0.0, self._index, timestamp_s, ok=True, reason="target not visible")
        return TrackResult(BoxXYWH(*self._truth), 1.0, self._index, timestamp_s)
