"""Input checks shared by every tracker: frames, boxes and the frame-size contract.

Each check raises `TrackerError` with a message that says what was wrong and what was expected.
"""

from __future__ import annotations

import math

import numpy as np

from tracker.types import BoxXYWH, TrackerError


def check_frame(frame_bgr: object, expected_hw: tuple[int, int] | None = None) -> np.ndarray:
    """Return the frame if it is a non-empty HxWx3 uint8 array (of the expected size, if one is given)."""
    if not isinstance(frame_bgr, np.ndarray):
        raise TrackerError(f"frame must be a numpy array (HxWx3 uint8 BGR); got {type(frame_bgr).__name__}")
    if frame_bgr.size == 0:
        raise TrackerError(f"frame is empty (shape {frame_bgr.shape})")
    if frame_bgr.ndim != 3 or frame_bgr.shape[2] != 3:
        raise TrackerError(f"frame must be HxWx3 (BGR); got shape {frame_bgr.shape}")
    if frame_bgr.dtype != np.uint8:
        raise TrackerError(f"frame dtype must be uint8; got {frame_bgr.dtype}")
    if expected_hw is not None and frame_bgr.shape[:2] != tuple(expected_hw):
        raise TrackerError(
            f"frame size changed mid-sequence: initialised on {expected_hw[1]}x{expected_hw[0]} (WxH), "
            f"got {frame_bgr.shape[1]}x{frame_bgr.shape[0]}; call initialize() again for a new stream"
        )
    return frame_bgr


def check_box(box_xywh: object, frame_hw: tuple[int, int]) -> BoxXYWH:
    """Return the box as BoxXYWH if it is finite, has positive size and overlaps the frame."""
    try:
        box = BoxXYWH.from_any(box_xywh)  # type: ignore[arg-type]
    except (TypeError, ValueError) as exc:
        raise TrackerError(f"box must be 4 numbers x,y,w,h; got {box_xywh!r}") from exc
    if not all(math.isfinite(v) for v in box.as_tuple()):
        raise TrackerError(f"box has a non-finite value: {box.as_tuple()}")
    if box.w <= 0 or box.h <= 0:
        raise TrackerError(f"box must have positive width and height; got w={box.w}, h={box.h}")
    height, width = frame_hw
    if box.x >= width or box.y >= height or box.x + box.w <= 0 or box.y + box.h <= 0:
        raise TrackerError(f"box {box.as_tuple()} lies entirely outside the {width}x{height} frame")
    return box
