"""The camera component's command checks, pure: TRACK_RECTANGLE / TRACK_POINT / SET_MESSAGE_INTERVAL parameters
(finite, in range, big enough) turned into a box or an interval, or into the refusal the ground station sees.

No state and no I/O: camera_component.py applies what these accept and sends the COMMAND_ACK.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

from pymavlink.dialects.v20 import common as mav2

BoxNorm = tuple[float, float, float, float]  # x, y, w, h in 0..1


@dataclass(frozen=True)
class Reply:
    """The COMMAND_ACK (result, param2 = the offending parameter) and the STATUSTEXT that explains it."""

    result: int
    param2: int = 0
    text: str = ""


def finite(*values: float) -> bool:
    return all(isinstance(v, (int, float)) and math.isfinite(v) for v in values)


def as_int(value: float) -> int | None:
    if not finite(value) or value != int(value):
        return None
    return int(value)


def camera_id_matches(value: float, component_id: int) -> bool | None:
    """True: for us; False: for another camera; None: not a valid camera id."""
    if not finite(value) or value != int(value) or not 0 <= value <= 255:
        return None
    return int(value) in (0, component_id)


def _check_unit_params(what: str, values: tuple[float, ...]) -> Reply | None:
    for index, value in enumerate(values, start=1):
        if not finite(value):
            return Reply(mav2.MAV_RESULT_DENIED, index, f"{what}: param{index} not finite")
        if not 0.0 <= value <= 1.0:
            return Reply(mav2.MAV_RESULT_DENIED, index, f"{what}: param{index}={value:.3g} not in 0..1")
    return None


def check_track_rectangle(x1: float, y1: float, x2: float, y2: float, width_px: int, height_px: int,
                          min_box_px: int) -> Reply | BoxNorm:
    """MAV_CMD_CAMERA_TRACK_RECTANGLE's corners as a box, or the refusal (size checked once video exists)."""
    refused = _check_unit_params("track rect", (x1, y1, x2, y2))
    if refused is not None:
        return refused
    if x2 <= x1:
        return Reply(mav2.MAV_RESULT_DENIED, 3, "track rect: right edge not right of left")
    if y2 <= y1:
        return Reply(mav2.MAV_RESULT_DENIED, 4, "track rect: bottom edge not below top")
    too_small = (x2 - x1) * width_px < min_box_px or (y2 - y1) * height_px < min_box_px
    if width_px > 0 and height_px > 0 and too_small:
        return Reply(mav2.MAV_RESULT_DENIED, 3, f"track rect: under {min_box_px} px")
    return (x1, y1, x2 - x1, y2 - y1)


def check_track_point(x: float, y: float, radius: float, width_px: int, height_px: int,
                      min_box_px: int) -> Reply | BoxNorm:
    """MAV_CMD_CAMERA_TRACK_POINT's point and radius as a box, or the refusal (needs the frame size)."""
    refused = _check_unit_params("track point", (x, y, radius))
    if refused is not None:
        return refused
    if width_px <= 0 or height_px <= 0:
        return Reply(mav2.MAV_RESULT_TEMPORARILY_REJECTED, 0, "track point: no video yet")
    return point_to_box_norm(x, y, radius, width_px, height_px, min_box_px)


def check_message_interval(message_id: float, interval_us: float, settable_id: int, default_hz: float,
                           max_hz: float) -> tuple[Reply, float | None]:
    """MAV_CMD_SET_MESSAGE_INTERVAL for `settable_id`: (ACCEPTED, the new interval in s or None = off), or
    (the refusal, None). -1 turns the stream off, 0 restores `default_hz`."""
    if as_int(message_id) != settable_id:
        return Reply(mav2.MAV_RESULT_DENIED, 1, f"msg interval: only {settable_id} settable"), None
    if not finite(interval_us):
        return Reply(mav2.MAV_RESULT_DENIED, 2, "msg interval: param2 not finite"), None
    if interval_us == -1:
        return Reply(mav2.MAV_RESULT_ACCEPTED), None
    if interval_us == 0:
        return Reply(mav2.MAV_RESULT_ACCEPTED), (1.0 / default_hz if default_hz > 0 else None)
    if interval_us < 0:
        return Reply(mav2.MAV_RESULT_DENIED, 2, "msg interval: negative (only -1 = off)"), None
    if 1e6 / interval_us > max_hz:
        return Reply(mav2.MAV_RESULT_DENIED, 2, f"msg interval: over {max_hz:g} Hz"), None
    if interval_us > 3600e6:
        return Reply(mav2.MAV_RESULT_DENIED, 2, "msg interval: over 1 hour"), None
    return Reply(mav2.MAV_RESULT_ACCEPTED), interval_us / 1e6


def point_to_box_norm(
    x_norm: float, y_norm: float, radius_norm: float, width_px: int, height_px: int, min_box_px: int
) -> tuple[float, float, float, float]:
    """TRACK_POINT's point + radius (radius normalized to the image width) as a square box clipped to the frame."""
    half_px = max(radius_norm * width_px, min_box_px / 2.0)
    cx_px, cy_px = x_norm * width_px, y_norm * height_px
    left = max(0.0, cx_px - half_px)
    top = max(0.0, cy_px - half_px)
    right = min(float(width_px), cx_px + half_px)
    bottom = min(float(height_px), cy_px + half_px)
    # keep the minimum size at the edges by shifting the box inwards
    if right - left < min_box_px:
        left, right = (0.0, float(min_box_px)) if left <= 0.0 else (width_px - float(min_box_px), float(width_px))
    if bottom - top < min_box_px:
        top, bottom = (0.0, float(min_box_px)) if top <= 0.0 else (height_px - float(min_box_px), float(height_px))
    return (left / width_px, top / height_px, (right - left) / width_px, (bottom - top) / height_px)
