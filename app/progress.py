"""Progress of a running pipeline on the terminal: a line every PROGRESS_PERIOD_S of wall time (mission time, state,
frames, rate, latency), and a warning when this machine cannot keep up with the video (frames dropped or passed over,
or a latency beyond the frame interval), so a long run or a slow machine never runs silent.

`RunWatch` only reads counters the pipeline keeps anyway (no per-frame work); `keep_up_problem` is pure.
"""
from __future__ import annotations

import logging
import math
import statistics
import threading
import time
from dataclasses import dataclass
from typing import Any

log = logging.getLogger(__name__)

PROGRESS_PERIOD_S = 10.0  # wall s between progress lines
LANDING_REPORT_S = 5.0  # wall s between "landing: altitude ..." lines while waiting for touch-down
BEHIND_FRAC_WARN = 0.10  # of the frames offered in a period, dropped or passed over as stale
LATENCY_FRAMES_WARN = 1.5  # capture -> setpoint latency median beyond this many frame intervals


@dataclass(frozen=True)
class Period:
    """What one progress period saw (counter differences)."""

    wall_s: float
    offered: int  # frames the source handed over (delivered + dropped in the mailbox)
    dropped: int  # replaced in the mailbox before the tracker took them
    stale: int  # taken but passed over for a fresher one
    processed: int
    latencies_ms: list[float]


def keep_up_problem(period: Period, frame_interval_s: float) -> str | None:
    """One line saying how this machine falls behind the video in `period`, or None while it keeps up."""
    behind = period.dropped + period.stale
    problems = []
    if period.offered >= 10 and behind / period.offered > BEHIND_FRAC_WARN:
        problems.append(f"{behind} of {period.offered} frames dropped or passed over")
    if period.latencies_ms:
        median = statistics.median(period.latencies_ms)
        if median > LATENCY_FRAMES_WARN * frame_interval_s * 1000.0:
            problems.append(f"capture -> setpoint latency {median:.0f} ms median against a "
                            f"{frame_interval_s * 1000.0:.0f} ms frame interval")
    if not problems:
        return None
    return ("this machine is not keeping up with the video: " + "; ".join(problems) + " in the last "
            f"{period.wall_s:.0f} s (the tracking step is slower than the frame interval beside the rest of the "
            "loop); following is less accurate. A lighter tracker (tracker.name: nano), a smaller camera.width_px "
            "or a less loaded machine helps")


class RunWatch:
    """A daemon thread beside `pipe.run()`: progress lines and the keep-up warning (at most once a minute)."""

    def __init__(self, pipe: Any, command: str, period_s: float = PROGRESS_PERIOD_S) -> None:
        self.pipe = pipe
        self.command = command
        self.period_s = period_s
        self.warnings = 0
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="run-watch", daemon=True)

    def start(self) -> RunWatch:
        self._thread.start()
        return self

    def stop(self) -> None:
        self._stop.set()

    def _counters(self) -> tuple[int, int, int, int, int]:
        pipe = self.pipe
        mailbox = getattr(pipe.source, "mailbox", None)
        delivered = int(getattr(mailbox, "delivered", 0) or 0)
        dropped = int(getattr(mailbox, "dropped", 0) or 0)
        return delivered, dropped, int(pipe.frames_skipped_stale), int(pipe.frames_processed), pipe.book.latency_count

    def _run(self) -> None:
        pipe = self.pipe
        interval_s = 1.0 / float(pipe.config.source.fps)
        last = self._counters()
        last_wall = time.monotonic()
        last_warning_wall = -1e9
        while not self._stop.wait(self.period_s):
            if pipe.summary:  # the run has finished
                return
            now = time.monotonic()
            counters = self._counters()
            latencies, _ = pipe.book.latencies_since(last[4])
            period = Period(now - last_wall, (counters[0] - last[0]) + (counters[1] - last[1]),
                            counters[1] - last[1], counters[2] - last[2], counters[3] - last[3], latencies)
            self.report(period, interval_s)
            problem = keep_up_problem(period, interval_s) if pipe.config.source.pace != "asap" else None
            if problem is not None and now - last_warning_wall >= 60.0:
                last_warning_wall = now
                self.warnings += 1
                log.warning("%s", problem)
                pipe.flog.write({"type": "event", "t_s": pipe.clock(), "event": "not_keeping_up", "message": problem,
                                 "frames_offered": period.offered, "frames_dropped": period.dropped,
                                 "frames_stale": period.stale})
            last, last_wall = counters, now

    def report(self, period: Period, interval_s: float) -> None:
        pipe = self.pipe
        state = pipe.link.state()
        alt = state.relative_alt_m
        lat = f", latency {statistics.median(period.latencies_ms):.0f} ms" if period.latencies_ms else ""
        fps = period.processed / period.wall_s if period.wall_s > 0 else 0.0
        alt_text = f", altitude {alt:.1f} m" if math.isfinite(alt) else ""  # NaN: no telemetry of it
        log.info("%s: T+%.0f s, %s, %d frames (%.1f fps)%s%s", self.command, pipe.clock(), pipe.sm.state.value,
                 pipe.frames_processed, fps, lat, alt_text)


__all__ = ["LANDING_REPORT_S", "PROGRESS_PERIOD_S", "Period", "RunWatch", "keep_up_problem"]
