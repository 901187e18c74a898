"""Phase lock of the fixed-rate setpoint stream to the commands it carries (pure: no clock, no threads).
More in docs/module_notes.md (flight.link.phase_lock).
"""
from __future__ import annotations

from collections import deque

from flight.control.checks import check_range


class PhaseLock:
    """Where the ticks should be, from how long each command waited for its tick."""

    def __init__(self, period_s: float, margin_s: float = 0.003, max_step_s: float = 0.001, window: int = 30,
                 quantile: float = 0.1, gain: float = 0.5) -> None:
        check_range("phase_lock.period_s", period_s, 0.001, 1.0)
        check_range("phase_lock.margin_s", margin_s, 0.0, period_s / 2)
        check_range("phase_lock.max_step_s", max_step_s, 0.0, period_s / 4)
        check_range("phase_lock.window", window, 5, 1000, integer=True)
        check_range("phase_lock.quantile", quantile, 0.0, 0.5)
        check_range("phase_lock.gain", gain, 0.0, 1.0)
        self.period_s = float(period_s)
        self.margin_s = float(margin_s)
        self.max_step_s = float(max_step_s)
        self.quantile = float(quantile)
        self.gain = float(gain)
        self._pending: list[float] = []  # arrival times since the last tick
        self._waits: deque[float] = deque(maxlen=int(window))  # tick time - arrival, per command carried
        self.locked = False
        self.shifted_s = 0.0  # sum of the corrections (for the log and tests)

    def arrived(self, t_s: float) -> None:
        """A command was stored at `t_s` (the next tick carries it)."""
        self._pending.append(float(t_s))

    def reset(self) -> None:
        """Forget the history (the stream stopped; commands will come at another phase)."""
        self._pending.clear()
        self._waits.clear()
        self.locked = False

    def correction_s(self, tick_s: float) -> float:
        """A tick went out at `tick_s`: the shift (s, negative = earlier) for the next tick time."""
        if self._pending:  # the newest command is the one this tick carried
            self._waits.append(tick_s - self._pending[-1])
        self._pending.clear()
        if len(self._waits) < self._waits.maxlen // 2:
            self.locked = False
            return 0.0
        cluster = _unwrapped(self._waits, self.period_s)
        n = len(cluster)
        low = cluster[int(self.quantile * (n - 1))]
        high = cluster[int((1.0 - self.quantile) * (n - 1))]
        if high - low > self.period_s / 2:  # arrivals all over the period (another rate): no phase to lock to
            self.locked = False
            return 0.0
        self.locked = True
        # bring the shortest waits (`low`, modulo the period) to the margin, the short way round
        err = (self.margin_s - low + self.period_s / 2) % self.period_s - self.period_s / 2
        shift = max(-self.max_step_s, min(self.max_step_s, self.gain * err))
        # the waits already measured were against the old phase: move them with it
        for i, w in enumerate(self._waits):
            self._waits[i] = w + shift
        self.shifted_s += shift
        return shift


def _unwrapped(waits: deque[float] | list[float], period_s: float) -> list[float]:
    """The waits modulo the period, sorted and cut open at the widest gap (so a cluster around the tick is
    contiguous: [P - 2 ms, P + 1 ms] rather than [1 ms, ..., P - 2 ms])."""
    phases = sorted(w % period_s for w in waits)
    gaps = [phases[i + 1] - phases[i] for i in range(len(phases) - 1)] + [phases[0] + period_s - phases[-1]]
    start = (max(range(len(gaps)), key=gaps.__getitem__) + 1) % len(phases)
    return phases[start:] + [p + period_s for p in phases[:start]]
