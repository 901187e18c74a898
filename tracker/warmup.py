"""A throwaway frame to warm a tracker up before the loop starts: the first calls of a fresh model build their
kernels (SGDViT here: 177 ms for the first step against 15 ms after), which would otherwise stall the loop at
lock-on and drop the frames behind it. Each tracker's `warm_up(frame_hw)` runs its calls on this frame and then
forgets it; `warm_up(tracker, frame_hw)` is what the application calls."""
from __future__ import annotations

import time

import numpy as np

from tracker.types import BoxXYWH, TrackerError

MIN_SIDE_PX = 32


def warm_up_frame(frame_hw: tuple[int, int]) -> tuple[np.ndarray, BoxXYWH]:
    """A seeded textured frame of `frame_hw` (height, width) with a bright block in the middle, and its box."""
    h, w = (int(v) for v in frame_hw)
    if h < MIN_SIDE_PX or w < MIN_SIDE_PX:
        raise TrackerError(f"warm_up: frame_hw={frame_hw} must be at least {MIN_SIDE_PX} px on each side")
    frame = np.random.default_rng(0).integers(0, 256, (h, w, 3), dtype=np.uint8)
    bw, bh = max(8, w // 10), max(8, h // 10)
    x, y = (w - bw) // 2, (h - bh) // 2
    frame[y:y + bh, x:x + bw] = (40, 40, 220)
    return frame, BoxXYWH(float(x), float(y), float(bw), float(bh))


def exercise(tracker: object, frame_hw: tuple[int, int], tracks: int = 3) -> tuple[np.ndarray, BoxXYWH]:
    """initialize and `tracks` steps of `tracker` (the Tracker protocol) on the throwaway frame; that frame and
    box, for a tracker's own further calls. Each tracker's warm_up calls this, then forgets the frame."""
    frame, box = warm_up_frame(frame_hw)
    tracker.initialize(frame, box)  # type: ignore[attr-defined]
    for _ in range(max(1, int(tracks))):
        tracker.track(frame)  # type: ignore[attr-defined]
    return frame, box


def warm_up(tracker: object, frame_hw: tuple[int, int]) -> float | None:
    """Warm `tracker` up for frames of `frame_hw`; the wall ms it took, or None for a tracker without warm_up."""
    method = getattr(tracker, "warm_up", None)
    if method is None:
        return None
    t0 = time.perf_counter()
    method(frame_hw)
    return (time.perf_counter() - t0) * 1000.0
