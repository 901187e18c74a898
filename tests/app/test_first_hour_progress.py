"""A new operator's first hour (issue 26), long runs: a progress line every few seconds, a warning when this
machine cannot keep up with the video, landing progress, and no 1,200-character config line on the terminal."""
from __future__ import annotations

import logging
import threading
import time
from types import SimpleNamespace

from app.progress import Period, RunWatch, keep_up_problem


def test_keeping_up_says_nothing_and_falling_behind_says_how() -> None:
    interval = 1 / 30
    assert keep_up_problem(Period(10.0, 300, 2, 3, 295, [15.0] * 290), interval) is None
    # the run: a 52.8 ms step against a 33 ms interval, 252 of 296 frames dropped or stale, 77 ms latency
    text = keep_up_problem(Period(10.0, 296, 164, 88, 44, [77.0] * 40), interval)
    assert text is not None and "not keeping up" in text and "252 of 296" in text and "77 ms" in text
    assert "nano" in text  # says what helps


class _Book:
    def __init__(self) -> None:
        self.latency_count = 0

    def latencies_since(self, count: int):
        return [80.0] * 20, count + 20


class _Log:
    def __init__(self) -> None:
        self.records: list[dict] = []

    def write(self, record: dict) -> None:
        self.records.append(record)


def test_the_watch_reports_progress_and_warns_once_while_behind(caplog) -> None:
    mailbox = SimpleNamespace(delivered=0, dropped=0)
    pipe = SimpleNamespace(source=SimpleNamespace(mailbox=mailbox), frames_skipped_stale=0, frames_processed=0,
                           book=_Book(), flog=_Log(), summary={}, clock=lambda: 12.0,
                           config=SimpleNamespace(source=SimpleNamespace(fps=30.0, pace="realtime")),
                           sm=SimpleNamespace(state=SimpleNamespace(value="FOLLOWING")),
                           link=SimpleNamespace(state=lambda: SimpleNamespace(relative_alt_m=10.0)))
    stop = threading.Event()

    def feed() -> None:  # a source the tracker falls behind: most frames dropped
        while not stop.is_set():
            mailbox.delivered += 1
            mailbox.dropped += 3
            pipe.frames_processed += 1
            time.sleep(0.002)

    feeder = threading.Thread(target=feed, daemon=True)
    with caplog.at_level(logging.INFO, logger="app.progress"):
        feeder.start()
        watch = RunWatch(pipe, "demo", period_s=0.1).start()
        time.sleep(0.45)
        watch.stop()
        stop.set()
    messages = [r.getMessage() for r in caplog.records]
    assert any(m.startswith("demo: T+12 s, FOLLOWING") and "altitude 10.0 m" in m for m in messages)
    warnings = [r for r in caplog.records if r.levelno == logging.WARNING]
    assert len(warnings) == 1 and "not keeping up" in warnings[0].getMessage()  # once a minute at most
    assert [r["event"] for r in pipe.flog.records] == ["not_keeping_up"]


def test_the_sim_config_line_is_not_on_the_terminal(caplog) -> None:
    from flight.sim.autopilot import SimAutopilot
    from flight.sim.config import SimConfig

    with caplog.at_level(logging.INFO, logger="flight.sim.autopilot"):
        sim = SimAutopilot(SimConfig(autopilot="px4", listen=["udp:127.0.0.1:0"], boot_delay_s=0.0)).start()
        sim.stop()
    assert caplog.records and all(len(r.getMessage()) < 300 for r in caplog.records)


def test_waiting_for_touch_down_says_how_it_goes(monkeypatch, caplog) -> None:
    from app import progress
    from app.run import simrun

    monkeypatch.setattr(progress, "LANDING_REPORT_S", 0.05)
    landed_at = time.monotonic() + 0.3
    session = SimpleNamespace(speedup=1.0, sim=SimpleNamespace(
        truth=lambda: SimpleNamespace(in_air=time.monotonic() < landed_at, down_m=-3.0)))
    with caplog.at_level(logging.INFO, logger="app.run.simrun"):
        assert simrun.wait_landed(session, timeout_sim_s=5.0)
    lines = [r.getMessage() for r in caplog.records]
    assert any(line.startswith("landing: altitude 3.0 m") for line in lines) and lines[-1].startswith("landed")
