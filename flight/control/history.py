"""A bounded history of vehicle states, to ask where the vehicle was pointing at a past time.

Pure data structure (no clocks): the link appends, the controller reads for latency compensation.
"""
from __future__ import annotations

import bisect
import math
import threading
from collections import deque

from flight.control.types import VehicleState


def wrap_deg(angle_deg: float) -> float:
    """Wrap an angle to (-180, 180]."""
    wrapped = math.fmod(angle_deg + 180.0, 360.0)
    if wrapped <= 0.0:
        wrapped += 360.0
    return wrapped - 180.0


class StateHistory:
    """Thread-safe ring buffer of VehicleState ordered by time_s."""

    def __init__(self, max_age_s: float = 5.0, max_len: int = 2000) -> None:
        self._max_age_s = max_age_s
        self._states: deque[VehicleState] = deque(maxlen=max_len)
        self._lock = threading.Lock()

    def append(self, state: VehicleState) -> None:
        with self._lock:
            if self._states and state.time_s < self._states[-1].time_s:
                return  # out-of-order sample: keep the buffer sorted
            self._states.append(state)
            while self._states and state.time_s - self._states[0].time_s > self._max_age_s:
                self._states.popleft()

    def latest(self) -> VehicleState | None:
        with self._lock:
            return self._states[-1] if self._states else None

    def __len__(self) -> int:
        with self._lock:
            return len(self._states)

    def snapshot(self) -> list[VehicleState]:
        with self._lock:
            return list(self._states)

    def yaw_at(self, time_s: float) -> float:
        """Heading at `time_s` (deg), interpolated along the shortest arc; NaN when the history is empty.

        Times before the oldest sample give the oldest heading; after the newest, the newest.
        """
        with self._lock:
            states = list(self._states)
        return yaw_at(states, time_s)


def yaw_at(states: list[VehicleState], time_s: float) -> float:
    """Heading at `time_s` from a time-sorted list of states (see StateHistory.yaw_at)."""
    if not states or not math.isfinite(time_s):
        return math.nan
    times = [s.time_s for s in states]
    i = bisect.bisect_left(times, time_s)
    if i <= 0:
        return states[0].yaw_deg
    if i >= len(states):
        return states[-1].yaw_deg
    a, b = states[i - 1], states[i]
    span = b.time_s - a.time_s
    frac = 0.0 if span <= 0 else (time_s - a.time_s) / span
    return (a.yaw_deg + frac * wrap_deg(b.yaw_deg - a.yaw_deg)) % 360.0
