"""The motion gates (tracker/motion_gate.py): the constant-velocity prediction, the jump test in target sizes,
the target's reach while lost, and the same-place test."""

from __future__ import annotations

import random

import pytest

from tracker.motion_gate import box_size_px, is_jump, jump_sizes, overlaps, predict_center, reach_px
from tracker.types import BoxXYWH


def _box(cx: float, cy: float, w: float = 60.0, h: float = 40.0) -> BoxXYWH:
    return BoxXYWH(cx - w / 2, cy - h / 2, w, h)


def _track(vx: float, vy: float, n: int = 8, dt: float = 1 / 15, jitter_px: float = 0.0, seed: int = 0):
    rng = random.Random(seed)
    return [(i * dt, _box(100 + vx * i * dt + rng.uniform(-jitter_px, jitter_px),
                          80 + vy * i * dt + rng.uniform(-jitter_px, jitter_px))) for i in range(n)]


def test_prediction_follows_a_constant_velocity():
    track = _track(30.0, -15.0)
    t = 8 / 15
    assert predict_center(track, t) == pytest.approx((100 + 30 * t, 80 - 15 * t))


def test_a_short_track_predicts_its_last_centre_and_an_empty_one_is_an_error():
    assert predict_center([(0.0, _box(10, 20)), (0.05, _box(14, 20))], 0.3) == (14.0, 20.0)
    with pytest.raises(ValueError, match="empty"):
        predict_center([], 0.0)


def test_jump_is_measured_in_target_sizes_from_the_prediction():
    track = _track(0.0, 0.0)
    assert box_size_px(track[-1][1]) == 60.0
    assert jump_sizes(track, 0.6, _box(130, 80)) == pytest.approx(0.5)
    assert not is_jump(track, 0.6, _box(115, 80), 0.3, 4.0)
    assert is_jump(track, 0.6, _box(130, 80), 0.3, 4.0)


def test_normal_motion_with_jitter_is_no_jump_but_a_twin_beside_it_is():
    for seed in range(20):
        track = _track(45.0, 10.0, jitter_px=3.0, seed=seed)  # 0.05 sizes of jitter, moving 0.75 sizes/s
        t = 8 / 15
        px, py = 100 + 45.0 * t, 80 + 10.0 * t
        assert not is_jump(track, t, _box(px + 3.0, py - 3.0), 0.3, 4.0)
        assert is_jump(track, t, _box(px, py + 26.0), 0.3, 4.0)  # 0.43 sizes off: the closest twin hop seen


def test_a_gap_in_the_frames_widens_the_gate_by_a_plausible_acceleration():
    track = _track(0.0, 0.0)
    last = track[-1][0]
    off = _box(130, 80)  # 0.5 sizes from the prediction
    assert is_jump(track, last + 0.1, off, 0.3, 4.0)  # 0.02 sizes wider
    assert not is_jump(track, last + 0.4, off, 0.3, 4.0)  # 0.32 sizes wider


def test_reach_grows_with_the_time_lost():
    assert reach_px(60.0, 0.0, 2.0, 1.5) == 120.0
    assert reach_px(60.0, 2.0, 2.0, 1.5) == 300.0
    assert reach_px(60.0, -1.0, 2.0, 1.5) == 120.0


def test_overlaps_is_the_same_place():
    assert overlaps(_box(100, 100), _box(120, 100))
    assert not overlaps(_box(100, 100), _box(140, 100))
