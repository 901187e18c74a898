"""MJPEG video for browsers and players: one encoder thread turns the pipeline's newest annotated frame into JPEG
(at most `max_fps`, only when the frame changed) once for every viewer, and hands each new JPEG to its listeners.

Served by web.py as `multipart/x-mixed-replace; boundary=frame` on /video.mjpg and as one JPEG on /snapshot.jpg.
"""
from __future__ import annotations

import logging
import threading
import time
from collections.abc import Callable

import cv2
import numpy as np

from app.priority import WEB_NICE, lower_thread_priority

log = logging.getLogger(__name__)

BOUNDARY = "frame"


class MjpegEncoder:
    """Keeps the latest JPEG (`latest()`); each listener is called with (seq, jpeg) after every new one.

    `encodes` counts the JPEGs made: one per new frame, however many viewers watch it.
    """

    def __init__(
        self,
        frame_source: Callable[[], np.ndarray | None],
        quality: int = 80,
        max_fps: float = 15.0,
    ) -> None:
        self._source = frame_source
        self._quality = int(quality)
        self._period_s = 1.0 / max_fps
        self._lock = threading.Lock()
        self._listeners: list[Callable[[int, bytes], None]] = []
        self._jpeg: bytes | None = None
        self._seq = 0
        self._last_frame: object = None
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self.encode_ms: float | None = None
        self.encodes = 0

    def add_listener(self, callback: Callable[[int, bytes], None]) -> None:
        """`callback(seq, jpeg)` runs on the encoder thread after each new JPEG; it must not block."""
        with self._lock:
            self._listeners.append(callback)

    def remove_listener(self, callback: Callable[[int, bytes], None]) -> None:
        with self._lock:
            if callback in self._listeners:
                self._listeners.remove(callback)

    def start(self) -> None:
        if self._thread is None:
            self._thread = threading.Thread(target=self._run, name="gcs-mjpeg", daemon=True)
            self._thread.start()
            lower_thread_priority(WEB_NICE, self._thread.native_id)  # viewers wait for the control path

    def stop(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=2.0)

    def _run(self) -> None:
        while not self._stop.is_set():
            started = time.monotonic()
            try:
                self.encode_once()
            except Exception:
                log.exception("MJPEG: encoding a frame failed")
            self._stop.wait(max(0.0, self._period_s - (time.monotonic() - started)))

    def encode_once(self) -> bool:
        """Encode the newest frame if it is new; True when a JPEG was produced."""
        frame = self._source()
        if frame is None or frame is self._last_frame:
            return False
        if not isinstance(frame, np.ndarray) or frame.ndim not in (2, 3) or frame.size == 0:
            return False
        started = time.perf_counter()
        ok, buf = cv2.imencode(".jpg", frame, [int(cv2.IMWRITE_JPEG_QUALITY), self._quality])
        if not ok:
            return False
        self.encode_ms = (time.perf_counter() - started) * 1000.0
        jpeg = buf.tobytes()
        with self._lock:
            self._jpeg = jpeg
            self._seq += 1
            self.encodes += 1
            self._last_frame = frame
            seq, listeners = self._seq, list(self._listeners)
        for callback in listeners:
            try:
                callback(seq, jpeg)
            except Exception:
                log.exception("MJPEG: a frame listener failed")
        return True

    def latest(self) -> tuple[int, bytes | None]:
        with self._lock:
            return self._seq, self._jpeg


STREAM_START = f"--{BOUNDARY}\r\n".encode("ascii")


def multipart_chunk(jpeg: bytes) -> bytes:
    """One part of the multipart/x-mixed-replace stream (after STREAM_START). Each part ends with the next
    boundary: browsers show a part only once they see the boundary after it, so this shows it at once."""
    head = f"Content-Type: image/jpeg\r\nContent-Length: {len(jpeg)}\r\n\r\n".encode("ascii")
    return head + jpeg + f"\r\n--{BOUNDARY}\r\n".encode("ascii")
