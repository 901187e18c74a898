"""bench pipeline --world: the figures timed alone (the world's render, track()) on the world's own frames."""
from __future__ import annotations

from types import SimpleNamespace

from app.bench.world import render_alone_ms, track_alone_ms
from app.config import WorldSection
from flight.control.types import CameraModel


def _config() -> SimpleNamespace:
    return SimpleNamespace(world=WorldSection(seed=3, distractors=2, extent_m=120, px_per_m=4),
                           camera=SimpleNamespace(model=lambda: CameraModel(width_px=160, height_px=90)),
                           mission=SimpleNamespace(takeoff_alt_m=12.0))


class _StubTracker:
    def __init__(self) -> None:
        self.init_box = None
        self.frames = []

    def initialize(self, image, box) -> None:
        self.init_box = box

    def track(self, image) -> None:
        self.frames.append(image.shape)


def test_render_and_track_alone_run_on_the_world_frames_from_the_lock_on_pose() -> None:
    assert render_alone_ms(_config(), frames=6) > 0.0
    tracker = _StubTracker()
    assert track_alone_ms(_config(), tracker, frames=8) is not None
    # one lock-on, then one track() a frame
    assert tracker.init_box is not None and len(tracker.frames) == 7 and tracker.frames[0] == (90, 160, 3)


def test_track_alone_at_the_frame_rate_paces_one_call_per_frame_period() -> None:
    import time

    tracker = _StubTracker()
    started = time.perf_counter()
    assert track_alone_ms(_config(), tracker, frames=8, frame_rate_hz=50.0) is not None
    elapsed = time.perf_counter() - started
    assert len(tracker.frames) == 7
    assert elapsed >= 7 * 0.02 * 0.99  # a sleep never ends early: 7 calls, one 20 ms period each


def test_inside_vs_alone_is_against_the_mean_of_the_known_alone_figures() -> None:
    from app.bench.world import _ratio

    assert _ratio(15.0, [10.0, 20.0]) == 1.0
    assert _ratio(15.0, [None, 10.0]) == 1.5
    assert _ratio(None, [10.0]) is None and _ratio(15.0, [None, None]) is None
