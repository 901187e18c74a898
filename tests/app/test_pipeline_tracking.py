"""Target selection, lock-on and per-frame tracking (app/pipeline/tracking.py) with a scripted tracker."""
from __future__ import annotations

import threading

import numpy as np
import pytest

from app.config import TargetSection
from app.errors import OperatorRefused
from app.eval_oracle import OracleTracker
from app.ingest import Frame
from app.pipeline.tracking import TrackingLoop, checked_selection, observation_of
from tracker.types import BoxXYWH, TrackResult

W, H = 160, 120


class ScriptedTracker:
    name = "scripted"

    def __init__(self, results: list[TrackResult] | None = None) -> None:
        self.results = list(results or [])
        self.initialized: list[tuple] = []

    def initialize(self, frame_bgr, box_xywh) -> None:
        self.initialized.append(tuple(box_xywh))

    def track(self, frame_bgr, timestamp_s=None) -> TrackResult:
        return self.results.pop(0)


def _frame(index: int = 0, stream_s: float = 0.0, truth: dict | None = None) -> Frame:
    return Frame(np.zeros((H, W, 3), np.uint8), index, 100.0 + stream_s, stream_s, truth=truth)


def _loop(tracker=None, target: TargetSection | None = None, truth: bool = False) -> TrackingLoop:
    return TrackingLoop(tracker or ScriptedTracker(), target or TargetSection(), min_box_px=4.0,
                        frame_size_px=(W, H), lock=threading.RLock(), auto_box_from_truth=truth)


@pytest.mark.parametrize(
    ("box", "fragment"),
    [
        ((0.1, 0.1, float("nan"), 0.2), "4 finite numbers"),
        ((0.1, 0.1, 0.2), "4 finite numbers"),
        ((0.1, 0.1, 0.0, 0.2), "empty"),
        ((0.9, 0.1, 0.2, 0.2), "outside the frame"),
        ((-0.1, 0.1, 0.2, 0.2), "outside the frame"),
        ((0.1, 0.1, 0.01, 0.2), "smaller than 4.0 px"),
    ],
)
def test_a_bad_selection_is_refused_with_its_reason(box, fragment) -> None:
    with pytest.raises(OperatorRefused, match=fragment):
        checked_selection(box, (W, H), 4.0)


def test_a_good_selection_is_four_floats() -> None:
    assert checked_selection((0, 0.25, 0.5, 0.5), (W, H), 4.0) == (0.0, 0.25, 0.5, 0.5)


@pytest.mark.parametrize(
    ("result", "valid", "box_norm"),
    [
        (TrackResult(BoxXYWH(16, 12, 32, 24), 0.8, 1, 0.0), True, (0.1, 0.1, 0.2, 0.2)),
        (TrackResult(BoxXYWH(16, 12, 32, 24), 0.1, 1, 0.0, ok=False), False, (0.0, 0.0, 0.0, 0.0)),
        (TrackResult(None, 0.0, 1, 0.0), False, (0.0, 0.0, 0.0, 0.0)),
    ],
)
def test_a_tracker_result_as_the_controller_sees_it(result, valid, box_norm) -> None:
    obs = observation_of(result, 5.0, W, H)
    assert obs.valid == valid and obs.capture_time_s == 5.0
    assert obs.box_norm == pytest.approx(box_norm)


def test_lock_on_clips_the_box_and_refuses_one_mostly_outside() -> None:
    tracker = ScriptedTracker()
    loop = _loop(tracker)
    obs = loop.initialize(_frame(), (-10.0, 20.0, 40.0, 30.0))
    assert tracker.initialized == [(0.0, 20.0, 30.0, 30.0)]
    assert obs.box_norm == pytest.approx((0.0, 20 / H, 30 / W, 30 / H)) and obs.score == 1.0
    assert not loop.locked  # published only by adopt(), under the pipeline's lock
    loop.adopt(obs)
    assert loop.locked and loop.obs is obs and loop.box_norm() == pytest.approx(obs.box_norm)
    with pytest.raises(ValueError, match="outside"):
        loop.initialize(_frame(), (W - 2.0, 10.0, 40.0, 40.0))


def test_an_operator_request_is_taken_once_in_pixels_of_the_frame() -> None:
    loop = _loop()
    assert loop.take_request() is None
    loop.request((0.5, 0.5, 0.25, 0.25))
    assert loop.take_request() == (80.0, 60.0, 40.0, 30.0)
    assert loop.take_request() is None


@pytest.mark.parametrize(
    ("target", "truth", "stream_s", "expected"),
    [
        (TargetSection(box="10,20,30,40"), False, 0.0, (10.0, 20.0, 30.0, 40.0)),
        (TargetSection(box="10,20,30,40", at_time_s=2.0), False, 1.0, None),  # not yet
        (TargetSection(box="0.5,0.5,0.25,0.25n", at_time_s=2.0), False, 2.0, (80.0, 60.0, 40.0, 30.0)),
        (TargetSection(), True, 0.0, (1.0, 2.0, 30.0, 20.0)),  # the synthetic world's known box
        (TargetSection(), False, 0.0, None),  # nothing without the operator
    ],
)
def test_the_initial_box_without_an_operator(target, truth, stream_s, expected) -> None:
    loop = _loop(target=target, truth=truth)
    found = loop.initial_box(_frame(stream_s=stream_s, truth={"box": [1, 2, 30, 20]}))
    assert (None if found is None else tuple(found[0])) == expected


def test_tracking_publishes_the_newest_observation_and_the_shown_box() -> None:
    results = [TrackResult(BoxXYWH(16, 12, 32, 24), 0.7, 1, 0.0), TrackResult(None, 0.2, 2, 0.0)]
    loop = _loop(ScriptedTracker(results))
    loop.adopt(loop.initialize(_frame(), (0.0, 0.0, 20.0, 20.0)))
    result, track_ms = loop.track(_frame(1))
    assert track_ms >= 0.0 and loop.obs is not None and loop.obs.valid
    assert loop.shown_box(result) == ([16.0, 12.0, 32.0, 24.0], pytest.approx(0.7))
    result, _ = loop.track(_frame(2))
    assert not loop.obs.valid and loop.shown_box(result) == (None, None) and loop.box_norm() is None
    loop.clear()
    assert not loop.locked and loop.obs is None and loop.latest_result is None


def test_a_truth_observer_is_shown_each_frame_first() -> None:
    loop = _loop(OracleTracker())
    loop.see(_frame(truth={"box": [10, 10, 20, 20]}))
    result, _ = loop.track(_frame())
    assert result.box == BoxXYWH(10, 10, 20, 20) and result.score == 1.0
    loop.see(_frame(truth={"box": None}))
    assert loop.track(_frame())[0].box is None
