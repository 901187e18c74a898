"""The phase lock of the fixed-rate stream (flight.link.phase_lock): pure, with simulated arrival times."""
from __future__ import annotations

import numpy as np
import pytest

from flight.control.types import ConfigError
from flight.link.phase_lock import PhaseLock

P = 1.0 / 30.0


def _run(lock: PhaseLock, arrival_phase_s: float, n: int, jitter_s: float = 0.0, cmd_period_s: float = P,
         seed: int = 0) -> tuple[list[float], list[float]]:
    """Ticks every P (plus the lock's shifts), commands every cmd_period_s at `arrival_phase_s`; returns the
    tick intervals and each carried command's wait."""
    rng = np.random.default_rng(seed)
    arrivals = [arrival_phase_s + k * cmd_period_s + float(rng.uniform(-jitter_s, jitter_s)) for k in range(n + 5)]
    tick, last_tick, i = 0.0, None, 0
    intervals, waits = [], []
    for _ in range(n):
        while i < len(arrivals) and arrivals[i] <= tick:
            lock.arrived(arrivals[i])
            last = arrivals[i]
            i += 1
            waits_this = tick - last
        if last_tick is not None:
            intervals.append(tick - last_tick)
        if i and arrivals[i - 1] > (last_tick if last_tick is not None else -1.0):
            waits.append(waits_this)
        last_tick = tick
        tick += P + lock.correction_s(tick)
    return intervals, waits


@pytest.mark.parametrize("phase_s", [0.002, 0.010, 0.020, 0.030, 0.0330])
def test_the_ticks_slide_to_just_after_the_commands(phase_s: float):
    lock = PhaseLock(P, margin_s=0.003, max_step_s=0.001)
    intervals, waits = _run(lock, phase_s, 300)
    assert lock.locked
    assert np.median(waits[-60:]) == pytest.approx(0.003, abs=0.0008)
    # never more than one step off the period: a steady stream
    assert max(abs(d - P) for d in intervals) <= 0.001 + 1e-9


def test_a_jittery_command_stream_is_caught_by_nine_ticks_in_ten():
    lock = PhaseLock(P, margin_s=0.002, max_step_s=0.001)
    _, waits = _run(lock, 0.015, 600, jitter_s=0.004)
    late = [w for w in waits[-200:] if w > P / 2]  # arrived just after a tick: waited almost a period
    assert len(late) <= 0.12 * 200
    assert np.median(waits[-200:]) < 0.010


@pytest.mark.parametrize("cmd_period_s", [1 / 20.0, 1 / 45.0, 1 / 29.0, 1 / 31.0])
def test_another_command_rate_never_drags_the_stream_off_its_rate(cmd_period_s: float):
    lock = PhaseLock(P)
    intervals, _ = _run(lock, 0.01, 3000, cmd_period_s=cmd_period_s)
    assert abs(lock.shifted_s) <= P  # at most one period's worth of phase in 100 s: no drift
    assert abs(np.mean(intervals) - P) < 0.001 * P  # the configured rate, within 0.1 %
    assert max(abs(d - P) for d in intervals) <= 0.001 + 1e-9


def test_no_commands_no_shift_and_reset_forgets():
    lock = PhaseLock(P)
    assert all(lock.correction_s(k * P) == 0.0 for k in range(50))
    _run(lock, 0.02, 100)
    assert lock.locked
    lock.reset()
    assert not lock.locked and lock.correction_s(0.0) == 0.0


@pytest.mark.parametrize("kw", [{"margin_s": 0.05}, {"max_step_s": -0.001}, {"window": 2}, {"gain": 2.0}])
def test_bad_settings_are_refused_by_name(kw: dict):
    with pytest.raises(ConfigError, match=next(iter(kw))):
        PhaseLock(P, **kw)
