"""Where a lost target is expected in the image, through the camera's own turn: the target's last image motion is
split into what the vehicle's turn did (a still point of the world moves too) and what the target did; the
search predicts the target's part along a straight line from its last box, and adds the camera's turn since then,
read from the heading history. A target followed in a turn stays still in the image while it is tracked, and
crosses the image once the lost-target hold stops the turn: the straight line alone would wait where it was lost.
Pure: the caller gives the heading lookup (capture s -> deg, NaN where unknown).
"""
from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

from flight.control.box_range import point_after_turn_px
from flight.control.history import wrap_deg
from flight.control.types import CameraModel

MIN_SPAN_S = 0.2  # a velocity needs boxes at least this far apart


@dataclass(frozen=True)
class TurnAwarePrediction:
    """The target at (x_px, y_px) at capture `t_s`, moving `velocity_px_s` against the still world (as seen with
    the heading it had then, `heading_deg`), in a frame of `frame_wh` pixels seen through `camera`."""

    camera: CameraModel
    heading_at: Callable[[float], float]
    frame_wh: tuple[int, int]
    t_s: float
    x_px: float
    y_px: float
    heading_deg: float
    velocity_px_s: tuple[float, float]
    horizon_s: float

    def __call__(self, t_s: float) -> tuple[float, float]:
        """The expected centre (frame px) at capture `t_s`; NaN where the heading then is unknown."""
        dt = min(max(t_s - self.t_s, 0.0), self.horizon_s)
        turn = wrap_deg(self.heading_at(t_s) - self.heading_deg)
        if not math.isfinite(turn):
            return math.nan, math.nan
        x = self.x_px + self.velocity_px_s[0] * dt
        y = self.y_px + self.velocity_px_s[1] * dt
        return _after_turn(self.camera, self.frame_wh, x, y, turn)


def _after_turn(camera: CameraModel, frame_wh: tuple[int, int], x_px: float, y_px: float,
                turn_deg: float) -> tuple[float, float]:
    """point_after_turn_px in a frame whose size may differ from the camera model's (a scaled source)."""
    sx, sy = camera.width_px / frame_wh[0], camera.height_px / frame_wh[1]
    x, y = point_after_turn_px(camera, x_px * sx, y_px * sy, turn_deg)
    return x / sx, y / sy


def _velocity(t0: float, p0: tuple[float, float], t1: float, p1: tuple[float, float]) -> tuple[float, float]:
    """From p0 at t0 to p1 at t1 (px/s); zero over less than MIN_SPAN_S."""
    if t1 - t0 < MIN_SPAN_S:
        return 0.0, 0.0
    return (p1[0] - p0[0]) / (t1 - t0), (p1[1] - p0[1]) / (t1 - t0)


def image_velocity(boxes: list[tuple[float, tuple[float, float]]]) -> tuple[float, float]:
    """The straight line through the image from the first to the last of `boxes` [(capture s, (x, y) px)]: the
    prediction where no heading is known."""
    (t0, p0), (t1, p1) = boxes[0], boxes[-1]
    return _velocity(t0, p0, t1, p1)


def turn_aware_prediction(camera: CameraModel, heading_at: Callable[[float], float], frame_wh: tuple[int, int],
                          boxes: list[tuple[float, tuple[float, float]]], horizon_s: float,
                          ) -> TurnAwarePrediction | None:
    """From the target's last trusted centres, `boxes` [(capture s, (x, y) px)] oldest first, ending at the box
    the search starts from: the prediction, or None where the headings are unknown (no telemetry yet, a replay
    without a vehicle) and the caller keeps the straight line of the image velocity alone."""
    if not boxes:
        return None
    t1, (x1, y1) = boxes[-1]
    h1 = heading_at(t1)
    if not math.isfinite(h1):
        return None
    t0, (x0, y0) = boxes[0]
    velocity = (0.0, 0.0)
    if t1 - t0 >= MIN_SPAN_S:
        h0 = heading_at(t0)
        if not math.isfinite(h0):
            return None
        still = _after_turn(camera, frame_wh, x0, y0, wrap_deg(h1 - h0))  # where the world seen at x0 went
        velocity = _velocity(t0, still, t1, (x1, y1))
    return TurnAwarePrediction(camera, heading_at, frame_wh, t1, x1, y1, h1, velocity, horizon_s)


__all__ = ["MIN_SPAN_S", "TurnAwarePrediction", "image_velocity", "turn_aware_prediction"]
