"""Ingest: latest-frame mailbox, image folders and video files, corrupt frames, pacing."""
from __future__ import annotations

import itertools
import threading
import time
from pathlib import Path

import cv2
import numpy as np
import pytest

from app.ingest import Frame, FrameMailbox, IngestError, VideoSource, classify


def _frame(i: int) -> Frame:
    return Frame(np.zeros((8, 8, 3), np.uint8), i, float(i), float(i))


def test_mailbox_keeps_only_the_newest_and_counts_drops() -> None:
    box = FrameMailbox()
    for i in range(5):
        assert box.put(_frame(i))
    got = box.get(timeout_s=0.1)
    assert got is not None and got.index == 4
    assert box.dropped == 4 and box.delivered == 1
    assert box.get(timeout_s=0.01) is None
    box.close()
    assert box.closed and not box.put(_frame(9))


def test_lossless_mailbox_waits_for_the_consumer() -> None:
    box = FrameMailbox(lossless=True)
    seen: list[int] = []

    def consume() -> None:
        while (f := box.get(timeout_s=1.0)) is not None:
            seen.append(f.index)

    t = threading.Thread(target=consume)
    t.start()
    for i in range(20):
        assert box.put(_frame(i), timeout_s=2.0)
    time.sleep(0.05)
    box.close()
    t.join(2.0)
    assert seen == list(range(20)) and box.dropped == 0


def _write_folder(folder: Path, n: int, corrupt: set[int] = frozenset()) -> None:
    folder.mkdir()
    for i in range(n):
        path = folder / f"{i:05d}.jpg"
        if i in corrupt:
            path.write_bytes(b"not a jpeg")
        else:
            img = np.full((48, 64, 3), i * 10 % 255, np.uint8)
            cv2.imwrite(str(path), img)


def _drain(source: VideoSource, timeout_s: float = 10.0) -> list[Frame]:
    frames = []
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        f = source.mailbox.get(timeout_s=0.5)
        if f is None:
            if source.mailbox.closed:
                break
            continue
        frames.append(f)
    source.stop()
    return frames


def test_folder_asap_delivers_every_frame_and_skips_corrupt(tmp_path: Path) -> None:
    folder = tmp_path / "seq"
    _write_folder(folder, 12, corrupt={3, 7})
    src = VideoSource(str(folder), pace="asap", fps=10)
    src.start()
    frames = _drain(src)
    assert [f.index for f in frames] == [i for i in range(12) if i not in (3, 7)]
    assert all(b.capture_time_s >= a.capture_time_s for a, b in itertools.pairwise(frames))
    assert frames[1].stream_time_s == pytest.approx(0.1)
    stats = src.stats()
    assert stats["frames_corrupt"] == 2 and stats["frames_dropped"] == 0 and stats["ended"]


def test_folder_realtime_paces_at_its_fps(tmp_path: Path) -> None:
    folder = tmp_path / "seq"
    _write_folder(folder, 6)
    src = VideoSource(str(folder), pace="realtime", fps=20)
    started = time.monotonic()
    src.start()
    frames = _drain(src)
    elapsed = time.monotonic() - started
    assert len(frames) >= 1
    assert elapsed >= 5 / 20 * 0.8  # 6 frames at 20 fps take at least 0.25 s


def test_video_file_is_read(tmp_path: Path) -> None:
    path = tmp_path / "clip.avi"
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"MJPG"), 25, (64, 48))
    assert writer.isOpened()
    for i in range(10):
        writer.write(np.full((48, 64, 3), i * 20, np.uint8))
    writer.release()
    src = VideoSource(str(path), pace="asap")
    src.start()
    frames = _drain(src)
    assert len(frames) == 10 and frames[0].image_bgr.shape == (48, 64, 3)


def test_classify_and_errors(tmp_path: Path) -> None:
    assert classify("0") == "camera"
    assert classify("rtsp://127.0.0.1/x") == "stream"
    assert classify("udp://127.0.0.1:5600") == "stream"
    assert classify("gst:videotestsrc ! appsink") == "gstreamer"
    assert classify(str(tmp_path)) == "folder"
    with pytest.raises(IngestError, match="no images"):
        VideoSource(str(tmp_path))
    with pytest.raises(IngestError):
        classify(str(tmp_path / "nothing_here"))


def test_stalled_stream_is_reported_and_reconnected() -> None:
    # Nothing listens on this loopback port: the stream cannot open, so the source retries with back-off.
    import socket

    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    src = VideoSource(f"http://127.0.0.1:{port}/video.mjpg", reconnect_backoff_s=0.05,
                      reconnect_backoff_max_s=0.1, max_reconnects=3)
    src.start()
    assert src.mailbox.get(timeout_s=15.0) is None
    deadline = time.monotonic() + 15
    while not src.stats()["ended"] and time.monotonic() < deadline:
        time.sleep(0.05)
    stats = src.stats()
    src.stop()
    assert stats["reconnects"] == 3 and "did not open" in stats["error"]
