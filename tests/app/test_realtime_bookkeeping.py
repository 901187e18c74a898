"""Real-time bookkeeping: the recorder drops (counts) frames rather than block, the timing block and the setpoint
timing reach summary.json and the report table, threads can lower their own priority. No timings asserted."""
from __future__ import annotations

import json
import threading
import time
from pathlib import Path

import numpy as np

from app.pipeline import Pipeline
from app.pipeline.records import setpoint_timing
from app.priority import lower_thread_priority
from app.recording import QueuedVideoRecorder
from app.summary import TIMING_STAGES, summary_table
from tests.app.test_app_pipeline import BoxTracker, FakeLink, ListSource, _config, _frames


def test_recorder_drops_and_counts_instead_of_blocking(tmp_path: Path) -> None:
    rec = QueuedVideoRecorder(tmp_path / "v.mp4", 30.0, queue_frames=2)
    release = threading.Event()
    entered = threading.Event()
    real_write = rec.recorder.write

    def slow_write(image: np.ndarray) -> None:
        entered.set()
        release.wait(10.0)
        real_write(image)

    rec.recorder.write = slow_write  # type: ignore[method-assign]
    img = np.zeros((48, 64, 3), np.uint8)
    assert rec.write(img)
    assert entered.wait(10.0)  # the encoder thread holds frame 0; two more fit the queue
    accepted = [rec.write(img) for _ in range(6)]
    assert accepted == [True, True, False, False, False, False]
    assert rec.frames_dropped == 4
    release.set()
    rec.close()
    assert rec.frames == 3 and rec.frames + rec.frames_dropped == 7
    assert rec.stats() == {"video_frames": 3, "video_frames_dropped": 4, "video_error": None}
    assert not rec.write(img) and rec.frames_dropped == 5  # after close: dropped, never raises


def test_offline_recorder_waits_instead_of_dropping(tmp_path: Path) -> None:
    rec = QueuedVideoRecorder(tmp_path / "v.mp4", 30.0, queue_frames=1, lossless=True)
    real_write = rec.recorder.write

    def slow_write(image: np.ndarray) -> None:
        time.sleep(0.02)
        real_write(image)

    rec.recorder.write = slow_write  # type: ignore[method-assign]
    img = np.zeros((48, 64, 3), np.uint8)
    assert all(rec.write(img) for _ in range(8))
    rec.close()
    assert rec.frames == 8 and rec.frames_dropped == 0


def test_recorder_failure_does_not_raise_into_the_loop(tmp_path: Path) -> None:
    rec = QueuedVideoRecorder(tmp_path / "v.mp4", 30.0)

    def broken(_image: np.ndarray) -> None:
        raise OSError("disk full")

    rec.recorder.write = broken  # type: ignore[method-assign]
    rec.write(np.zeros((48, 64, 3), np.uint8))
    rec.close()
    assert "disk full" in rec.stats()["video_error"]


def test_summary_has_the_timing_block_and_setpoint_timing(tmp_path: Path) -> None:
    pipe = Pipeline(_config(box="100,40,40,40", auto_follow=True), link=FakeLink(), source=ListSource(_frames(20)),
                    tracker=BoxTracker(), out_dir=tmp_path)
    summary = pipe.run(end_action="hold")
    on_disk = json.loads((tmp_path / "summary.json").read_text())
    for s in (summary, on_disk):
        assert set(s["timing"]) == set(TIMING_STAGES)
        for key in ("queue_ms", "track_ms", "latency_ms"):
            row = s["timing"][key]
            assert row["n"] > 0 and row["median"] is not None and row["p95"] is not None
        assert s["timing"]["capture_ms"]["n"] == 0  # a list source does not time its capture
        assert "setpoint_timing" in s
    lines = "\n".join(summary_table(summary))
    assert "time track (ms) med/p95" in lines and "time latency (ms) med/p95" in lines


def test_setpoint_timing_figures() -> None:
    sends = [0.0, 0.05, 0.10, 0.16, 0.20, 0.25]
    t = setpoint_timing(sends, 0.0, 20.0)
    assert t["configured_hz"] == 20.0 and t["intervals"] == 5
    assert abs(t["achieved_hz"] - 20.0) < 1e-9 and abs(t["jitter_ms_max"] - 10.0) < 1e-6
    assert setpoint_timing(sends, None, 20.0) == {} and setpoint_timing(sends[:2], 0.0, 20.0) == {}


def test_lower_thread_priority_only_lowers() -> None:
    out: list = []
    t = threading.Thread(target=lambda: out.append(lower_thread_priority(3)))
    t.start()
    t.join()
    assert out[0] is None or out[0] >= 3
    assert lower_thread_priority(0) is None
