"""Video ingest: a source thread per stream (file, image folder, camera, RTSP/UDP/HTTP, GStreamer) feeding a
latest-frame mailbox. Every frame carries a capture timestamp on the pipeline clock; stale frames are dropped
and counted; stalled streams are reported and reconnected with back-off; corrupt frames are skipped and counted.
"""
from __future__ import annotations

import logging
import re
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Protocol

import cv2
import numpy as np

from app.errors import IngestError

log = logging.getLogger(__name__)

IMAGE_SUFFIXES = (".jpg", ".jpeg", ".png", ".bmp", ".tif", ".tiff", ".webp")
VIDEO_SUFFIXES = (".mp4", ".avi", ".mkv", ".mov", ".m4v", ".webm", ".mpg", ".mpeg", ".ts")
STREAM_SCHEMES = ("rtsp://", "rtsps://", "rtmp://", "udp://", "tcp://", "http://", "https://", "srt://")




@dataclass(frozen=True)
class Frame:
    """One video frame as the pipeline sees it."""

    image_bgr: np.ndarray
    index: int  # position in the stream (0-based, counts skipped frames too)
    capture_time_s: float  # pipeline clock when the frame was captured / read
    stream_time_s: float  # time of the frame within the stream (index / fps for files)
    truth: dict | None = None  # ground truth carried by synthetic sources (box, vehicle pose)


@dataclass
class IngestStats:
    frames_read: int = 0
    frames_delivered: int = 0
    frames_dropped: int = 0  # replaced in the mailbox before the consumer took them
    frames_corrupt: int = 0
    stalls: int = 0
    reconnects: int = 0
    ended: bool = False
    error: str = ""

    def as_dict(self) -> dict:
        return dict(self.__dict__)


class FrameMailbox:
    """Holds at most one frame. `lossless=False`: a new frame replaces an unread one (counted as dropped).
    `lossless=True`: put() waits for the consumer (files played as fast as possible, nothing lost)."""

    def __init__(self, lossless: bool = False) -> None:
        self.lossless = lossless
        self._frame: Frame | None = None
        self._closed = False
        self._cond = threading.Condition()
        self.dropped = 0
        self.delivered = 0
        self._last_offer_wall_s: float | None = None
        self._pending_puts = 0

    def source_idle_s(self) -> float | None:
        """Wall seconds since the source last offered a frame; 0 while one waits to be taken; None before any.

        This is what "the video stalled" means: a slow consumer (tracker) is not a stalled source."""
        with self._cond:
            if self._last_offer_wall_s is None:
                return None
            if self._frame is not None or self._pending_puts > 0:
                return 0.0
            return time.monotonic() - self._last_offer_wall_s

    def put(self, frame: Frame, timeout_s: float | None = None) -> bool:
        """Offer a frame; returns False when the mailbox is closed (or a lossless put timed out)."""
        with self._cond:
            self._last_offer_wall_s = time.monotonic()
            self._pending_puts += 1
            try:
                return self._put_locked(frame, timeout_s)
            finally:
                self._pending_puts -= 1
                self._last_offer_wall_s = time.monotonic()

    def _put_locked(self, frame: Frame, timeout_s: float | None) -> bool:
        # called with self._cond held
        if self.lossless:
            deadline = None if timeout_s is None else time.monotonic() + timeout_s
            while self._frame is not None and not self._closed:
                remaining = None if deadline is None else deadline - time.monotonic()
                if remaining is not None and remaining <= 0:
                    return False
                self._cond.wait(remaining if remaining is not None else 0.1)
        if self._closed:
            return False
        if self._frame is not None:
            self.dropped += 1
        self._frame = frame
        self._cond.notify_all()
        return True

    def get(self, timeout_s: float | None = None) -> Frame | None:
        """The newest frame, waiting up to timeout_s; None on timeout or when closed and empty."""
        with self._cond:
            deadline = None if timeout_s is None else time.monotonic() + timeout_s
            while self._frame is None and not self._closed:
                remaining = None if deadline is None else deadline - time.monotonic()
                if remaining is not None and remaining <= 0:
                    return None
                self._cond.wait(remaining if remaining is not None else 0.1)
            frame, self._frame = self._frame, None
            if frame is not None:
                self.delivered += 1
            self._cond.notify_all()
            return frame

    def close(self) -> None:
        with self._cond:
            self._closed = True
            self._cond.notify_all()

    @property
    def closed(self) -> bool:
        with self._cond:
            return self._closed and self._frame is None


class FrameSource(Protocol):
    """What the pipeline needs of a source (video sources and the synthetic world both implement it)."""

    mailbox: FrameMailbox

    def start(self) -> None: ...

    def stop(self) -> None: ...

    def stats(self) -> dict: ...


def gstreamer_available() -> bool:
    """Whether this OpenCV build can open GStreamer pipelines (checked at run time)."""
    info = cv2.getBuildInformation()
    for line in info.splitlines():
        if line.strip().startswith("GStreamer:"):
            return "YES" in line
    return False


def classify(uri: str) -> str:
    """Kind of a source URI: folder, file, camera, stream or gstreamer."""
    if uri.startswith("gst:"):
        return "gstreamer"
    if uri.strip().isdigit():
        return "camera"
    if uri.startswith(STREAM_SCHEMES):
        return "stream"
    path = Path(uri)
    if path.is_dir():
        return "folder"
    if path.is_file() or path.suffix.lower() in VIDEO_SUFFIXES:
        return "file"
    if uri.startswith("/dev/video"):
        return "camera"
    raise IngestError(
        f"source {uri!r}: not a folder, video file, camera index, stream URL ({', '.join(STREAM_SCHEMES)}) "
        "or gst:PIPELINE"
    )


GROUNDTRUTH_NAMES = ("groundtruth_rect.txt", "groundtruth.txt")


def first_images(folder: str | Path, limit: int | None = None) -> list[Path]:
    """The image files of a folder in name order (at most `limit`)."""
    files = sorted(p for p in Path(folder).iterdir() if p.suffix.lower() in IMAGE_SUFFIXES)
    return files if limit is None else files[:limit]


def resolve_sequence(uri: str) -> tuple[Path, Path | None]:
    """An image folder and its ground-truth file: a sequence folder (img/ + groundtruth_rect.txt, the UAV123 /
    DTB70 / OTB layout) resolves to its img/ folder; an img/ folder finds the ground truth beside it."""
    folder = Path(uri)
    if not first_images(folder, 1) and (folder / "img").is_dir():
        folder = folder / "img"
    for place in (folder, folder.parent):
        for name in GROUNDTRUTH_NAMES:
            if (place / name).is_file():
                return folder, place / name
    return folder, None


def read_groundtruth(path: str | Path) -> list[list[float] | None]:
    """One X,Y,W,H box per line (comma, tab or space separated); None where the target is absent (NaN, 0 size)."""
    boxes: list[list[float] | None] = []
    for line in Path(path).read_text(encoding="utf-8", errors="replace").splitlines():
        parts = [p for p in re.split(r"[,\s]+", line.strip()) if p]
        try:
            values = [float(p) for p in parts[:4]]
        except ValueError:
            values = []
        ok = len(values) == 4 and all(np.isfinite(values)) and values[2] > 0 and values[3] > 0
        boxes.append(values if ok else None)
    return boxes


def _valid_image(image: object) -> bool:
    return (
        isinstance(image, np.ndarray)
        and image.ndim == 3
        and image.shape[2] == 3
        and image.shape[0] >= 8
        and image.shape[1] >= 8
        and image.dtype == np.uint8
    )


class VideoSource:
    """A thread reading one source into a FrameMailbox.

    pace="realtime": files and folders are played at their frame rate (live sources always are);
    pace="asap": as fast as the consumer takes them, losslessly.
    """

    def __init__(
        self,
        uri: str,
        pace: str = "realtime",
        fps: float = 30.0,
        loop: bool = False,
        stall_report_s: float = 1.0,
        reconnect_backoff_s: float = 0.5,
        reconnect_backoff_max_s: float = 8.0,
        max_reconnects: int = 1000,
        clock: Callable[[], float] = time.monotonic,
        start_time_s: float = 0.0,
        truth_boxes: list[list[float] | None] | None = None,
    ) -> None:
        self.uri = uri
        self.truth_boxes = truth_boxes  # per-frame ground truth (sequence folders), recorded with each frame
        self.kind = classify(uri)
        if self.kind == "gstreamer" and not gstreamer_available():
            raise IngestError(f"source {uri!r} is a GStreamer pipeline but this OpenCV build has no GStreamer")
        self.live = self.kind in ("camera", "stream", "gstreamer")
        self.pace = "realtime" if self.live else pace
        self.fps = fps
        self.loop = loop
        self.stall_report_s = stall_report_s
        self.backoff_s = reconnect_backoff_s
        self.backoff_max_s = reconnect_backoff_max_s
        self.max_reconnects = max_reconnects
        self.clock = clock
        self.start_time_s = start_time_s
        self.mailbox = FrameMailbox(lossless=(self.pace == "asap"))
        self._stats = IngestStats()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._files: list[Path] = []
        self.last_frame_time_s: float | None = None
        if self.kind == "folder":
            self._files = first_images(resolve_sequence(uri)[0])
            if not self._files:
                raise IngestError(f"source {uri!r}: the folder holds no images ({', '.join(IMAGE_SUFFIXES)})")
        elif self.kind == "file" and not Path(uri).is_file():
            raise IngestError(f"source {uri!r}: no such file")

    # --- lifecycle -----------------------------------------------------------------------------------------
    def start(self) -> None:
        self._thread = threading.Thread(target=self._run, name=f"ingest:{self.kind}", daemon=True)
        self._thread.start()

    def stop(self) -> None:
        self._stop.set()
        self.mailbox.close()
        if self._thread is not None and self._thread is not threading.current_thread():
            self._thread.join(timeout=5.0)

    def stats(self) -> dict:
        self._stats.frames_dropped = self.mailbox.dropped
        self._stats.frames_delivered = self.mailbox.delivered
        return self._stats.as_dict()

    # --- reading --------------------------------------------------------------------------------------------
    def _run(self) -> None:
        try:
            if self.kind == "folder":
                self._run_folder()
            else:
                self._run_capture()
        except Exception as exc:
            log.exception("ingest thread failed")
            self._stats.error = f"{type(exc).__name__}: {exc}"
        finally:
            self._stats.ended = True
            self.mailbox.close()

    def _deliver(self, image: np.ndarray, index: int, stream_time_s: float, wall_start: float) -> bool:
        if self.pace == "realtime" and not self.live:
            delay = wall_start + (stream_time_s - self.start_time_s) - time.monotonic()
            if delay > 0 and self._stop.wait(delay):
                return False
        truth = None
        if self.truth_boxes is not None:
            truth = {"box": self.truth_boxes[index] if index < len(self.truth_boxes) else None}
        frame = Frame(image, index, self.clock(), stream_time_s, truth)
        self._stats.frames_read += 1
        self.last_frame_time_s = frame.capture_time_s
        while not self._stop.is_set():
            if self.mailbox.put(frame, timeout_s=0.5):
                return True
            if self.mailbox.closed or not self.mailbox.lossless:
                return False
        return False

    def _run_folder(self) -> None:
        while not self._stop.is_set():
            wall_start = time.monotonic()
            first = round(self.start_time_s * self.fps)
            for index in range(first, len(self._files)):
                if self._stop.is_set():
                    return
                image = cv2.imread(str(self._files[index]), cv2.IMREAD_COLOR)
                if not _valid_image(image):
                    self._stats.frames_corrupt += 1
                    log.warning("skipping corrupt frame %s", self._files[index])
                    continue
                if not self._deliver(image, index, index / self.fps, wall_start):
                    return
            if not self.loop:
                return

    def _open(self) -> cv2.VideoCapture:
        if self.kind == "camera":
            target: int | str = int(self.uri) if self.uri.strip().isdigit() else self.uri
            return cv2.VideoCapture(target)
        if self.kind == "gstreamer":
            return cv2.VideoCapture(self.uri[len("gst:"):], cv2.CAP_GSTREAMER)
        if self.kind == "stream":
            return cv2.VideoCapture(self.uri, cv2.CAP_FFMPEG)
        return cv2.VideoCapture(self.uri)

    def _run_capture(self) -> None:
        backoff = self.backoff_s
        reconnects = 0
        index = 0
        while not self._stop.is_set():
            cap = self._open()
            if not cap.isOpened():
                cap.release()
                if not self.live:
                    raise IngestError(f"cannot open video {self.uri!r}")
                reconnects += 1
                if reconnects > self.max_reconnects:
                    raise IngestError(f"stream {self.uri!r} did not open after {self.max_reconnects} tries")
                self._stats.reconnects += 1
                log.warning("stream %s not available; retrying in %.1f s", self.uri, backoff)
                if self._stop.wait(backoff):
                    return
                backoff = min(backoff * 2.0, self.backoff_max_s)
                continue
            fps = cap.get(cv2.CAP_PROP_FPS)
            fps = fps if fps and 1.0 <= fps <= 240.0 else self.fps
            if not self.live and self.start_time_s > 0:
                cap.set(cv2.CAP_PROP_POS_FRAMES, round(self.start_time_s * fps))
                index = round(self.start_time_s * fps)
            wall_start = time.monotonic()
            last_ok = time.monotonic()
            stalled = False
            consecutive_fail = 0
            while not self._stop.is_set():
                ok, image = cap.read()
                if not ok:
                    if not self.live:
                        consecutive_fail += 1
                        total = cap.get(cv2.CAP_PROP_FRAME_COUNT)
                        if total and index < total - 1 and consecutive_fail < 10:
                            self._stats.frames_corrupt += 1  # a frame that would not decode
                            index += 1
                            continue
                        break
                    if not stalled and time.monotonic() - last_ok > self.stall_report_s:
                        stalled = True
                        self._stats.stalls += 1
                        log.warning("stream %s stalled (no frame for %.1f s)", self.uri, self.stall_report_s)
                    break  # reconnect
                consecutive_fail = 0
                if not _valid_image(image):
                    self._stats.frames_corrupt += 1
                    index += 1
                    continue
                last_ok = time.monotonic()
                backoff = self.backoff_s
                stream_time = (cap.get(cv2.CAP_PROP_POS_MSEC) / 1000.0) if self.live else index / fps
                if not self._deliver(image, index, stream_time, wall_start):
                    cap.release()
                    return
                index += 1
            cap.release()
            if not self.live:
                if self.loop and not self._stop.is_set():
                    index = 0
                    continue
                return
            self._stats.reconnects += 1
            log.warning("reconnecting to %s in %.1f s", self.uri, backoff)
            if self._stop.wait(backoff):
                return
            backoff = min(backoff * 2.0, self.backoff_max_s)


def source_from_config(section: object, clock: Callable[[], float] = time.monotonic) -> VideoSource:
    """Build a VideoSource from an app.config.SourceSection."""
    return VideoSource(
        uri=section.uri,  # type: ignore[attr-defined]
        pace=section.pace,  # type: ignore[attr-defined]
        fps=section.fps,  # type: ignore[attr-defined]
        loop=section.loop,  # type: ignore[attr-defined]
        stall_report_s=section.stall_report_s,  # type: ignore[attr-defined]
        reconnect_backoff_s=section.reconnect_backoff_s,  # type: ignore[attr-defined]
        reconnect_backoff_max_s=section.reconnect_backoff_max_s,  # type: ignore[attr-defined]
        max_reconnects=section.max_reconnects,  # type: ignore[attr-defined]
        clock=clock,
    )


__all__ = [
    "Frame",
    "FrameMailbox",
    "FrameSource",
    "IngestError",
    "IngestStats",
    "VideoSource",
    "classify",
    "first_images",
    "gstreamer_available",
    "read_groundtruth",
    "resolve_sequence",
    "source_from_config",
]
