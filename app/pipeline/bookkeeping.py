"""Frame and latency bookkeeping of a run: capture-to-setpoint latency per frame record, the processed frame rate,
and the choice of a fresher frame over a stale one (counted). No I/O: times come in as arguments.
"""
from __future__ import annotations

import bisect
import threading
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass

from app.ingest import Frame, FrameMailbox

# a frame record waits this long (wall s) for the setpoint carrying its command before it is written without one
HANDOFF_WAIT_S = 1.0
# while following, a tracked frame's command may still come from the fixed-rate controller for this long (wall s)
COMMAND_WAIT_S = 0.5


@dataclass
class PendingRecord:
    """A frame record waiting for the setpoint-sent time of the first command computed from it."""

    record: dict
    capture_wall_s: float
    handoff_wall_s: float | None = None
    tracked_wall_s: float | None = None  # when track() returned (the control stage starts)


LATENCIES_KEPT = 20_000  # about 11 min at 30 fps


class LatencyBook:
    """Capture-to-setpoint latency: a frame record is held until the link has sent the setpoint of the first
    command computed from the frame's observation, then released with `latency_ms` (thread-safe), and with the
    last two stages of it: `control_ms` (track() returned -> the command handed to the link) and `send_ms`
    (handed -> the setpoint sent)."""

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self._pending: list[PendingRecord] = []
        self._by_obs: dict[float, PendingRecord] = {}
        self._early: dict[float, float] = {}  # capture time -> handoff wall time, command before its record
        # the latest latencies (every one is in its frame record): bounded, so hours of flight hold no more
        self.latencies_ms: deque[float] = deque(maxlen=LATENCIES_KEPT)
        self.latency_count = 0  # latencies ever added

    @property
    def holding(self) -> int:
        """How many records are held (waiting for their setpoint)."""
        return len(self._pending)

    @property
    def last_latency_ms(self) -> float | None:
        return self.latencies_ms[-1] if self.latencies_ms else None

    def latencies_since(self, count: int) -> tuple[list[float], int]:
        """The latencies added after the first `count` (those still kept), and the count now."""
        with self._lock:
            total = self.latency_count
            new = min(max(total - int(count), 0), len(self.latencies_ms))
            return (list(self.latencies_ms)[len(self.latencies_ms) - new:] if new else []), total

    def command_handed_off(self, capture_time_s: float, wall_s: float) -> None:
        """A command computed from the observation of the frame captured at `capture_time_s` went to the link."""
        with self._lock:
            pend = self._by_obs.get(capture_time_s)
            if pend is not None and pend.handoff_wall_s is None:
                pend.handoff_wall_s = wall_s
            elif pend is None:
                self._early[capture_time_s] = wall_s

    def add(self, record: dict, capture_time_s: float, capture_wall_s: float, tracked: bool,
            tracked_wall_s: float | None = None) -> None:
        """Hold a frame record; `tracked`: the frame produced an observation (a command may follow), at
        `tracked_wall_s`."""
        with self._lock:
            pend = PendingRecord(record, capture_wall_s, self._early.pop(capture_time_s, None), tracked_wall_s)
            self._pending.append(pend)
            if tracked and pend.handoff_wall_s is None:
                self._by_obs[capture_time_s] = pend
            self._early.clear()

    def release(self, send_times: list[float], now_wall_s: float, following: bool,
                final: bool = False) -> list[dict]:
        """The records whose latency is known (or will never be), in order; the others stay held.
        `send_times`: the link's setpoint send times (wall s, sorted); `final`: release everything."""
        with self._lock:
            if not self._pending:
                return []
            keep: list[PendingRecord] = []
            out: list[dict] = []
            for pend in self._pending:
                lat = None
                if pend.handoff_wall_s is not None:
                    i = bisect.bisect_left(send_times, pend.handoff_wall_s)
                    if i < len(send_times):
                        lat = (send_times[i] - pend.capture_wall_s) * 1000.0
                        pend.record["send_ms"] = (send_times[i] - pend.handoff_wall_s) * 1000.0
                        if pend.tracked_wall_s is not None:
                            pend.record["control_ms"] = (pend.handoff_wall_s - pend.tracked_wall_s) * 1000.0
                    elif not final and now_wall_s - pend.handoff_wall_s < HANDOFF_WAIT_S:
                        keep.append(pend)
                        continue
                elif not final and now_wall_s - pend.capture_wall_s < COMMAND_WAIT_S and following:
                    keep.append(pend)  # its command may still come (fixed-rate controller)
                    continue
                if lat is not None:
                    pend.record["latency_ms"] = lat
                    self.latencies_ms.append(lat)
                    self.latency_count += 1
                out.append(pend.record)
                self._by_obs.pop(pend.record["t_s"], None)
            self._pending = keep
            return out


class FrameRate:
    """Frames processed per second over the last 30 frames (wall clock)."""

    def __init__(self) -> None:
        self._times: list[float] = []

    def tick(self, wall_s: float) -> None:
        self._times.append(wall_s)
        if len(self._times) > 120:
            del self._times[:60]

    def fps(self) -> float:
        times = self._times[-30:]
        if len(times) < 2 or times[-1] <= times[0]:
            return 0.0
        return (len(times) - 1) / (times[-1] - times[0])


class FreshFramePicker:
    """`frame`, or the next one when `frame` is already stale and the next is due within one interval.

    A tracker a little slower than the camera otherwise always starts on a frame about half an interval
    old; waiting for the next capture instead trades a little throughput for fresher observations (and a
    few idle milliseconds for the other threads on a small CPU). Off for lossless (as-fast-as-possible)
    sources, before lock-on and with source.max_frame_age_ms = 0."""

    def __init__(self, max_frame_age_ms: float, time_scale: float, clock: Callable[[], float]) -> None:
        self.max_age_s = max_frame_age_ms / 1000.0 * time_scale  # mission seconds
        self.time_scale = time_scale
        self.clock = clock  # mission clock
        self.frame_interval_s: float | None = None  # stream frame interval, mission seconds (estimated)
        self.skipped_stale = 0  # newest frames passed over for a fresher one
        self._prev: tuple[int, float] | None = None  # (index, capture time) of the last frame taken

    def pick(self, frame: Frame, mailbox: FrameMailbox, locked: bool) -> Frame:
        prev, self._prev = self._prev, (frame.index, frame.capture_time_s)
        if prev is not None and frame.index > prev[0] and frame.capture_time_s > prev[1]:
            est = (frame.capture_time_s - prev[1]) / (frame.index - prev[0])
            last = self.frame_interval_s
            self.frame_interval_s = est if last is None else 0.8 * last + 0.2 * est
        interval = self.frame_interval_s
        if self.max_age_s <= 0.0 or interval is None or not locked or mailbox.lossless:
            return frame
        age = self.clock() - frame.capture_time_s
        if age <= self.max_age_s or age >= interval:
            return frame
        newer = mailbox.get(timeout_s=(interval - age) / self.time_scale + 0.005)
        if newer is None:
            return frame
        self.skipped_stale += 1
        self._prev = (newer.index, newer.capture_time_s)
        return newer
