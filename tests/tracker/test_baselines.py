"""Nano / MIL baselines behind the Tracker protocol, and make_tracker."""

from __future__ import annotations

import numpy as np
import pytest

from tracker.baselines import NANO_MODEL_ENV, SHIPPED_NANO_MODEL_DIR, MILTracker, NanoTracker, make_tracker
from tracker.types import Tracker, TrackerError


def _scene(k: int) -> np.ndarray:
    """A textured square moving 4 px right per frame on a noisy background."""
    rng = np.random.default_rng(0)
    frame = rng.integers(90, 110, (160, 240, 3), dtype=np.uint8)
    patch = np.random.default_rng(1).integers(0, 255, (30, 30, 3), dtype=np.uint8)
    frame[60:90, 50 + 4 * k : 80 + 4 * k] = patch
    return frame


def test_nano_loads_the_shipped_model_unless_a_folder_is_named(monkeypatch, tmp_path):
    monkeypatch.delenv(NANO_MODEL_ENV, raising=False)
    assert NanoTracker().model_dir == SHIPPED_NANO_MODEL_DIR
    with pytest.raises(TrackerError, match=r"NanoTrack model file missing: .*nanotrack_backbone_sim\.onnx"):
        NanoTracker(tmp_path)
    monkeypatch.setenv(NANO_MODEL_ENV, str(tmp_path / "elsewhere"))
    with pytest.raises(TrackerError, match="elsewhere"):
        make_tracker("nano")


def test_make_tracker_names_and_options():
    with pytest.raises(TrackerError, match="unknown tracker 'kcf'"):
        make_tracker("kcf")
    with pytest.raises(TrackerError, match="unknown options"):
        make_tracker("mil", speed=3)
    t = make_tracker("MIL")
    assert isinstance(t, MILTracker) and isinstance(t, Tracker) and t.name == "mil"


def test_mil_follows_a_moving_square():
    t = make_tracker("mil")
    t.initialize(_scene(0), (50, 60, 30, 30))
    for k in range(1, 9):
        res = t.track(_scene(k), timestamp_s=k * 0.1)
    assert res.frame_index == 8 and res.timestamp_s == pytest.approx(0.8)
    assert res.ok and res.score in (0.0, 1.0)
    # true centre x = 50 + 15 + 4 * 8 = 97, start 65: MIL must have followed most of the way (it is stochastic)
    assert abs(res.box.center[0] - 97) < 12 and abs(res.box.center[1] - 75) < 8


def test_opencv_trackers_reject_bad_input():
    t = MILTracker()
    with pytest.raises(TrackerError, match="before initialize"):
        t.track(_scene(0))
    with pytest.raises(TrackerError, match="uint8"):
        t.initialize(_scene(0).astype(np.float32), (50, 60, 30, 30))
    with pytest.raises(TrackerError, match="positive width"):
        t.initialize(_scene(0), (50, 60, 0, 30))
    with pytest.raises(TrackerError, match="outside"):
        t.initialize(_scene(0), (500, 60, 10, 30))
    t.initialize(_scene(0), (50, 60, 30, 30))
    with pytest.raises(TrackerError, match="frame size changed"):
        t.track(_scene(1)[:100])
    with pytest.raises(TrackerError, match="HxWx3"):
        t.track(_scene(1)[:, :, 0])


@pytest.mark.shared
def test_nano_tracks_and_scores_in_unit_range(shared):
    model = shared("models/nanotrack_v2")
    t = make_tracker("nano", model_dir=str(model))
    t.initialize(_scene(0), (50, 60, 30, 30))
    res = t.track(_scene(1))
    assert res.ok and 0.0 <= res.score <= 1.0 and res.frame_index == 1


def test_opencv_warm_up_leaves_the_tracker_uninitialised():
    from tracker.warmup import warm_up

    t = MILTracker()
    assert warm_up(t, (120, 160)) is not None
    with pytest.raises(TrackerError, match="before initialize"):
        t.track(np.zeros((120, 160, 3), np.uint8))
    assert warm_up(object(), (120, 160)) is None  # a tracker without warm_up is left alone
