"""Where the search expects a lost target, through the camera's own turn (app/pipeline/prediction.py and its
use by app/pipeline/reacquire.py): a target followed in a turn, still in the image while tracked, is expected to
cross the image once the vehicle stops turning; a target moving in the image with the camera still keeps its
straight line; the prediction follows the heading while the vehicle still turns; unknown headings fall back to
the image velocity alone, and never move the predicted position off the frame or to NaN."""
from __future__ import annotations

import math

import numpy as np
import pytest

from app.pipeline.prediction import turn_aware_prediction
from app.pipeline.reacquire import ReacquireUnit
from app.recording import FlightLog
from app.state import AppState, Transition
from flight.control.types import CameraModel
from tracker.reacquire import ReacquireConfig
from tracker.types import BoxXYWH, TrackResult

CAM = CameraModel(mount_pitch_down_deg=0.0)
RATE_DEG_S = 20.0
STOP_S = 1.0  # the vehicle turns right at RATE_DEG_S until this capture s (the loss), then holds its heading


def _heading(t: float) -> float:
    return RATE_DEG_S * min(t, STOP_S)


def _tracked_in_turn(t0: float = 0.0, t1: float = STOP_S) -> list[tuple[float, tuple[float, float]]]:
    return [(t0 + i * 0.1, (320.0, 180.0)) for i in range(round((t1 - t0) / 0.1) + 1)]


def test_a_target_followed_in_a_turn_is_expected_to_cross_the_image_once_the_turn_stops() -> None:
    predict = turn_aware_prediction(CAM, _heading, (640, 360), _tracked_in_turn(), horizon_s=3.0)
    assert predict is not None
    x_stopped, y = predict(STOP_S + 0.5)
    # the target keeps going round at RATE_DEG_S: half a second on, the still camera sees it 10 deg to the right
    assert x_stopped == pytest.approx(320.0 + CAM.fx_px * math.tan(math.radians(RATE_DEG_S * 0.5)), rel=0.03)
    assert y == pytest.approx(180.0, abs=1.0)


def test_while_the_vehicle_still_turns_with_it_the_target_is_expected_where_it_was() -> None:
    def turning(t: float) -> float:
        return RATE_DEG_S * t

    predict = turn_aware_prediction(CAM, turning, (640, 360), _tracked_in_turn(), horizon_s=3.0)
    # within a few pixels: the target's own line is straight in pixels, the turn is in angle
    assert predict(STOP_S + 0.5) == pytest.approx((320.0, 180.0), abs=4.0)


def test_with_the_camera_still_the_image_velocity_is_the_straight_line() -> None:
    boxes = [(i * 0.1, (300.0 + 10.0 * i, 180.0)) for i in range(11)]  # 100 px/s to the right
    predict = turn_aware_prediction(CAM, lambda t: 45.0, (640, 360), boxes, horizon_s=3.0)
    assert predict(1.5) == pytest.approx((450.0, 180.0), abs=0.5)
    assert predict(10.0) == pytest.approx((300.0 + 100.0 * 4.0, 180.0), abs=0.5)  # the line for horizon_s only


def test_a_source_scaled_from_the_camera_model_is_predicted_in_its_own_pixels() -> None:
    boxes = [(t, (x / 2.0, y / 2.0)) for t, (x, y) in _tracked_in_turn()]
    half = turn_aware_prediction(CAM, _heading, (320, 180), boxes, horizon_s=3.0)
    full = turn_aware_prediction(CAM, _heading, (640, 360), _tracked_in_turn(), horizon_s=3.0)
    x, y = full(STOP_S + 0.5)
    assert half(STOP_S + 0.5) == pytest.approx((x / 2.0, y / 2.0), abs=0.5)


def test_unknown_headings_give_no_prediction_or_nan() -> None:
    assert turn_aware_prediction(CAM, lambda t: math.nan, (640, 360), _tracked_in_turn(), 3.0) is None
    assert turn_aware_prediction(CAM, _heading, (640, 360), [], 3.0) is None
    predict = turn_aware_prediction(CAM, lambda t: 0.0 if t <= STOP_S else math.nan, (640, 360),
                                    _tracked_in_turn(), 3.0)
    assert all(math.isnan(v) for v in predict(STOP_S + 1.0))


class _Tracker:
    def search(self, frame_bgr, center_xy, target_wh, crop_scale=1.0, top_k=3):
        return []

    def search_crop_px(self, target_wh, crop_scale=1.0) -> float:
        return 60.0 * crop_scale

    def resume(self, frame_bgr, box_xywh) -> None:
        pass


def _unit(tmp_path, heading_at) -> ReacquireUnit:
    unit = ReacquireUnit(_Tracker(), "auto", ReacquireConfig(), FlightLog(tmp_path / "log.jsonl"), lambda: 0.0,
                         0.5, camera=CAM, heading_at=heading_at)
    for t, (x, y) in _tracked_in_turn(0.0, 1.3):
        unit.note(TrackResult(BoxXYWH(x - 20.0, y - 15.0, 40.0, 30.0), 0.9, 1, verification=0.9),
                  AppState.FOLLOWING, t)
    unit.on_transition(Transition(1.4, AppState.FOLLOWING, AppState.LOST, "COASTING: target not seen"))
    unit.step(np.zeros((360, 640, 3), np.uint8), 1.5)
    return unit


def test_the_applications_search_predicts_through_the_camera_turn(tmp_path) -> None:
    def heading(t: float) -> float:
        return RATE_DEG_S * min(t, 1.0)  # the search starts from the box 0.3 s before the last: at 1.0 s

    unit = _unit(tmp_path, heading)
    x, _ = unit.search.predicted_center(2.0)
    assert x == pytest.approx(320.0 + CAM.fx_px * math.tan(math.radians(RATE_DEG_S)), rel=0.03)
    unit.close()


def test_without_headings_the_search_keeps_the_image_velocity(tmp_path) -> None:
    unit = _unit(tmp_path, lambda t: math.nan)
    assert unit.search.predicted_center(2.0) == pytest.approx((320.0, 180.0))
    unit.close()
