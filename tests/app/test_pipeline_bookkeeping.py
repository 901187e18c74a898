"""Latency bookkeeping, frame rate and the fresher-frame choice (app/pipeline/bookkeeping.py), on fake times."""
from __future__ import annotations

import numpy as np
import pytest

from app.ingest import Frame, FrameMailbox
from app.pipeline.bookkeeping import COMMAND_WAIT_S, HANDOFF_WAIT_S, FrameRate, FreshFramePicker, LatencyBook


def _record(t_s: float) -> dict:
    return {"type": "frame", "t_s": t_s}


def test_latency_is_capture_to_the_first_setpoint_after_the_handoff() -> None:
    book = LatencyBook()
    book.add(_record(1.0), 1.0, capture_wall_s=10.0, tracked=True)
    book.command_handed_off(1.0, wall_s=10.020)
    out = book.release([9.99, 10.031, 10.08], now_wall_s=10.05, following=True)
    assert [r["t_s"] for r in out] == [1.0]
    assert out[0]["latency_ms"] == pytest.approx(31.0)
    assert book.last_latency_ms == pytest.approx(31.0) and book.holding == 0


def test_a_command_handed_off_before_its_record_is_kept_for_it() -> None:
    book = LatencyBook()  # per-frame schedule: the controller steps before the frame is recorded
    book.command_handed_off(2.0, wall_s=20.010)
    book.add(_record(2.0), 2.0, capture_wall_s=20.0, tracked=True)
    out = book.release([20.015], now_wall_s=20.02, following=True)
    assert out[0]["latency_ms"] == pytest.approx(15.0)


@pytest.mark.parametrize(
    ("handoff", "send_times", "age_s", "following", "final", "released", "latency"),
    [
        (None, [], 0.0, True, False, False, None),  # following: its command may still come
        (None, [], COMMAND_WAIT_S + 0.01, True, False, True, None),  # too late: written without a latency
        (None, [], 0.0, False, False, True, None),  # not following: no command will come
        (0.01, [], 0.02, True, False, False, None),  # handed off, setpoint not sent yet
        (0.01, [], HANDOFF_WAIT_S + 0.02, True, False, True, None),  # the setpoint never came
        (None, [], 0.0, True, True, True, None),  # the end of the run releases everything
    ],
)
def test_records_are_held_until_their_latency_is_known(handoff, send_times, age_s, following, final, released,
                                                       latency) -> None:
    book = LatencyBook()
    book.add(_record(0.0), 0.0, capture_wall_s=100.0, tracked=True)
    if handoff is not None:
        book.command_handed_off(0.0, wall_s=100.0 + handoff)
    out = book.release(send_times, now_wall_s=100.0 + age_s, following=following, final=final)
    assert bool(out) == released and book.holding == (0 if released else 1)
    if released:
        assert out[0].get("latency_ms") == latency


def test_untracked_frames_get_no_latency_from_a_later_command() -> None:
    book = LatencyBook()
    book.add(_record(0.0), 0.0, capture_wall_s=1.0, tracked=False)
    book.command_handed_off(0.0, wall_s=1.01)  # not this record's: it had no observation
    out = book.release([1.02], now_wall_s=2.0, following=True)
    assert "latency_ms" not in out[0]


def test_frame_rate_over_the_last_frames() -> None:
    rate = FrameRate()
    assert rate.fps() == 0.0
    for i in range(200):
        rate.tick(i * 0.05)
    assert rate.fps() == pytest.approx(20.0)


def _frame(index: int, capture_s: float) -> Frame:
    return Frame(np.zeros((4, 4, 3), np.uint8), index, capture_s, capture_s)


class _Clock:
    def __init__(self, now: float) -> None:
        self.now = now

    def __call__(self) -> float:
        return self.now


@pytest.mark.parametrize(
    ("now_s", "locked", "lossless", "max_age_ms", "picked_index"),
    [
        (0.150, True, False, 20.0, 2),  # 50 ms old, the next due within the interval: wait for it
        (0.110, True, False, 20.0, 1),  # fresh enough
        (0.210, True, False, 20.0, 1),  # older than one interval: a newer one would already be here
        (0.150, False, False, 20.0, 1),  # before lock-on: take what comes
        (0.150, True, True, 20.0, 1),  # lossless source: every frame counts
        (0.150, True, False, 0.0, 1),  # switched off
    ],
)
def test_a_stale_frame_gives_way_to_the_next_when_it_is_due(now_s, locked, lossless, max_age_ms,
                                                            picked_index) -> None:
    clock = _Clock(0.0)
    picker = FreshFramePicker(max_age_ms, time_scale=1.0, clock=clock)
    mailbox = FrameMailbox(lossless=lossless)
    picker.pick(_frame(0, 0.0), mailbox, locked)  # learns the interval from two frames
    clock.now = now_s
    if not lossless:
        mailbox.put(_frame(2, 0.2))
    picked = picker.pick(_frame(1, 0.1), mailbox, locked)
    assert picked.index == picked_index
    assert picker.frame_interval_s == pytest.approx(0.1)
    assert picker.skipped_stale == (1 if picked_index == 2 else 0)


def test_latencies_are_bounded_and_read_since_a_count():
    from app.pipeline import bookkeeping

    book = bookkeeping.LatencyBook()
    for i in range(bookkeeping.LATENCIES_KEPT + 50):
        book.add({"t_s": float(i)}, float(i), 0.0, tracked=True)
        book.command_handed_off(float(i), 0.001 * i)
        book.release([0.001 * i + 0.01], 0.001 * i + 0.02, following=True)
    assert len(book.latencies_ms) == bookkeeping.LATENCIES_KEPT
    assert book.latency_count == bookkeeping.LATENCIES_KEPT + 50
    recent, count = book.latencies_since(book.latency_count - 3)
    assert len(recent) == 3 and count == book.latency_count
    assert book.latencies_since(count) == ([], count)
    old, _ = book.latencies_since(0)  # older than what is kept: what is kept
    assert len(old) == bookkeeping.LATENCIES_KEPT
