"""Unit tests of the link benchmark's pure statistics."""
from __future__ import annotations

import math

import pytest

from flight.sim.bench import interval_stats


def test_interval_stats_of_a_perfect_stream():
    times = [0.05 * i for i in range(101)]
    stats = interval_stats(times, 20.0)
    assert stats["rate_hz"] == pytest.approx(20.0)
    assert stats["p50_ms"] == pytest.approx(50.0)
    assert stats["jitter_p99_ms"] == pytest.approx(0.0, abs=1e-9)


def test_interval_stats_sees_one_late_setpoint():
    times = [0.05 * i for i in range(200)]
    times[100] += 0.03  # one setpoint 30 ms late: its interval 80 ms, the next 20 ms
    stats = interval_stats(times, 20.0)
    assert stats["p50_ms"] == pytest.approx(50.0)
    assert stats["jitter_p50_ms"] == pytest.approx(0.0, abs=1e-9)
    assert 0.0 < stats["jitter_p99_ms"] <= 30.0 + 1e-9
    assert stats["rate_hz"] == pytest.approx(20.0, rel=1e-3)


def test_interval_stats_of_too_few_samples_is_nan_not_an_error():
    stats = interval_stats([1.0], 20.0)
    assert stats["rate_hz"] == 0.0 and math.isnan(stats["p99_ms"])
