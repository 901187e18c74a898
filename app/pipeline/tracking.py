"""The tracking half of the pipeline: target selection (operator box, station box, the world's known box), lock-on,
and frames -> tracker -> Observation, the newest of which the control loop reads.
"""
from __future__ import annotations

import math
import threading
import time
from collections.abc import Callable

from app.config import TargetSection, parse_box
from app.errors import OperatorRefused
from app.ingest import Frame
from app.pipeline.ports import TruthObserver
from flight.control.types import Observation
from tracker.types import BoxXYWH, Tracker, TrackResult
from tracker.warmup import warm_up

BoxPx = tuple[float, float, float, float]  # x, y, w, h in pixels
BoxNorm = tuple[float, float, float, float]  # x, y, w, h as fractions of the frame


def checked_selection(box_norm: BoxNorm, frame_size_px: tuple[int, int], min_box_px: float) -> BoxNorm:
    """The operator's box as 4 floats, or OperatorRefused naming what is wrong with it."""
    values = tuple(float(v) for v in box_norm)
    if len(values) != 4 or not all(math.isfinite(v) for v in values):
        raise OperatorRefused(f"select_target: box {box_norm!r} must be 4 finite numbers x, y, w, h (0..1)")
    x, y, w, h = values
    if w <= 0 or h <= 0:
        raise OperatorRefused(f"select_target: box {box_norm!r} is empty (w and h must be > 0)")
    if x < 0 or y < 0 or x + w > 1.0 + 1e-6 or y + h > 1.0 + 1e-6:
        raise OperatorRefused(f"select_target: box {box_norm!r} is outside the frame (x, y, x+w, y+h in 0..1)")
    if w * frame_size_px[0] < min_box_px or h * frame_size_px[1] < min_box_px:
        raise OperatorRefused(f"select_target: box {box_norm!r} is smaller than {min_box_px} px")
    return (x, y, w, h)


def observation_of(result: TrackResult, capture_time_s: float, width_px: int, height_px: int) -> Observation:
    """A tracker result as the controller sees it (a failed frame is an invalid observation)."""
    if result.box is not None and result.ok:
        b = result.box
        return Observation((b.x / width_px, b.y / height_px, b.w / width_px, b.h / height_px), float(result.score),
                           capture_time_s, valid=True)
    return Observation((0.0, 0.0, 0.0, 0.0), float(result.score), capture_time_s, valid=False)


class TrackingLoop:
    """Target selection and per-frame tracking. `obs` (the newest observation) and the pending selection are
    shared with other threads under `lock` (the pipeline's control lock)."""

    def __init__(self, tracker: Tracker, target: TargetSection, min_box_px: float, frame_size_px: tuple[int, int],
                 lock: threading.RLock, auto_box_from_truth: bool = False) -> None:
        self.tracker = tracker
        self.target = target
        self.min_box_px = min_box_px
        self.frame_size_px = frame_size_px  # (width, height) of the newest frame
        self.lock = lock
        self.auto_box_from_truth = auto_box_from_truth
        self.locked = False  # locked on a target
        self.auto_follow_done = False  # the station's box was applied (auto-follow asked for once)
        self.obs: Observation | None = None  # newest observation (under lock)
        self.latest_result: TrackResult | None = None  # what the panel shows
        self.select_error = ""
        self._requested: BoxNorm | None = None
        # while the target is lost: whether a result may reach the controller (app/pipeline/reacquire.py)
        self.gate: Callable[[TrackResult], bool] | None = None
        self.gated = False  # the last tracked frame's box was held back from the controller by the gate

    def warm_up(self) -> float | None:
        """Warm the tracker up for this loop's frame size before frames flow (tracker/warmup.py); the wall ms it
        took, or None for a tracker without warm_up."""
        w, h = self.frame_size_px
        return warm_up(self.tracker, (h, w))

    # --- selection ----------------------------------------------------------------------------------------------
    def request(self, box_norm: BoxNorm) -> None:
        """Ask for a lock-on on this (checked) box; applied by the tracking thread on its next frame."""
        with self.lock:
            self._requested = box_norm

    def take_request(self) -> BoxPx | None:
        """The requested box in pixels of the current frame size, once."""
        with self.lock:
            box, self._requested = self._requested, None
        if box is None:
            return None
        w, h = self.frame_size_px
        return (box[0] * w, box[1] * h, box[2] * w, box[3] * h)

    def initial_box(self, frame: Frame) -> tuple[BoxPx, str] | None:
        """The box to lock on without an operator: the station's (from its time on), else the world's truth."""
        tgt = self.target
        if tgt.box is not None:
            if frame.stream_time_s + 1e-9 < tgt.at_time_s:
                return None
            values, normalized = parse_box(tgt.box)
            if normalized:
                h, w = frame.image_bgr.shape[:2]
                values = (values[0] * w, values[1] * h, values[2] * w, values[3] * h)
            return values, f"box from the station config / command line at {frame.stream_time_s:.2f} s"
        if self.auto_box_from_truth and frame.truth and frame.truth.get("box") is not None:
            x, y, w, h = (float(v) for v in frame.truth["box"])
            return (x, y, w, h), "the synthetic world's known target box"
        return None

    def initialize(self, frame: Frame, box_px: BoxPx) -> Observation:
        """Start the tracker on `box_px` (clipped to the frame); ValueError when too little of it is inside.
        Returns the lock-on observation; `adopt()` publishes it."""
        h, w = frame.image_bgr.shape[:2]
        x, y, bw, bh = box_px
        x0, y0 = max(0.0, x), max(0.0, y)
        x1, y1 = min(float(w), x + bw), min(float(h), y + bh)
        if x1 - x0 < self.min_box_px or y1 - y0 < self.min_box_px:
            raise ValueError(f"target box {box_px} lies (mostly) outside the {w}x{h} frame")
        self.tracker.initialize(frame.image_bgr, (x0, y0, x1 - x0, y1 - y0))
        self.latest_result = TrackResult(BoxXYWH(x0, y0, x1 - x0, y1 - y0), 1.0, frame.index, frame.capture_time_s)
        return Observation((x0 / w, y0 / h, (x1 - x0) / w, (y1 - y0) / h), 1.0, frame.capture_time_s)

    def adopt(self, obs: Observation) -> None:
        """Locked on: `obs` is the newest observation (call under lock)."""
        self.locked = True
        self.obs = obs

    def clear(self) -> None:
        """Forget the target: no box, no score, no pending selection (call under lock)."""
        self.locked = False
        self.obs = None
        self.latest_result = None
        self._requested = None

    # --- per frame ----------------------------------------------------------------------------------------------
    def see(self, frame: Frame) -> None:
        """Every frame, before anything else: its size, and its truth for a tracker that is shown it."""
        h, w = frame.image_bgr.shape[:2]
        self.frame_size_px = (w, h)
        if isinstance(self.tracker, TruthObserver):
            self.tracker.observe_truth(frame.truth)

    def track(self, frame: Frame) -> tuple[TrackResult, float]:
        """Track one frame (locked on); publishes its observation. Returns (result, tracker time in ms)."""
        h, w = frame.image_bgr.shape[:2]
        started = time.perf_counter()
        result = self.tracker.track(frame.image_bgr, frame.capture_time_s)
        track_ms = (time.perf_counter() - started) * 1000.0
        self.latest_result = result
        obs = observation_of(result, frame.capture_time_s, w, h)
        self.gated = obs.valid and self.gate is not None and not self.gate(result)
        if self.gated:
            obs = Observation((0.0, 0.0, 0.0, 0.0), float(result.score), frame.capture_time_s, valid=False)
        with self.lock:
            self.obs = obs
        return result, track_ms

    def box_norm(self) -> BoxNorm | None:
        """The shown box, normalized (None when not locked or the tracker has none)."""
        res = self.latest_result
        if res is None or res.box is None or not self.locked:
            return None
        w, h = self.frame_size_px
        b = res.box
        return (b.x / w, b.y / h, b.w / w, b.h / h)

    def shown_box(self, result: TrackResult | None) -> tuple[list[float] | None, float | None]:
        """(box px, score) for this frame's record and overlay: none when this frame's tracker result has none."""
        res = self.latest_result
        box: list[float] | None = None
        score: float | None = None
        if self.locked and res is not None and res.box is not None:
            box, score = list(res.box.as_tuple()), float(res.score)
        if result is not None and result.box is None:
            box = None
        return box, score
