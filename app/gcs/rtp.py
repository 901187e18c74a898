"""RTP/H.264 over UDP for QGroundControl (its default video source is "UDP h.264 video stream" on port 5600),
through OpenCV's GStreamer backend. Whether this OpenCV has GStreamer is checked at run time; without it, RTP is
reported unavailable with the reason (the MJPEG stream on the web server always works).
"""
from __future__ import annotations

import logging
import re
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from app.gcs.config import GcsError, RtpConfig

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class GStreamerSupport:
    available: bool
    reason: str  # why not, or the version line that says yes


def parse_gstreamer_support(build_information: str) -> GStreamerSupport:
    """Read OpenCV's build information: the Video I/O section's `GStreamer: YES (version)` or `NO`."""
    for line in build_information.splitlines():
        match = re.match(r"\s*GStreamer:\s*(.*)$", line)
        if match:
            value = match.group(1).strip()
            if value.upper().startswith("YES"):
                return GStreamerSupport(True, f"OpenCV has GStreamer {value[3:].strip(' ()') or ''}".strip())
            return GStreamerSupport(False, f"this OpenCV build has no GStreamer (build information says {value!r})")
    return GStreamerSupport(False, "this OpenCV build does not mention GStreamer in its build information")


def gstreamer_support() -> GStreamerSupport:
    import cv2

    return parse_gstreamer_support(cv2.getBuildInformation())


def rtp_pipeline(host: str, port: int, bitrate_kbit_s: int) -> str:
    """The GStreamer sink pipeline: BGR frames in, H.264 (zero latency, keyframe every second) as RTP to host:port."""
    return (
        "appsrc ! videoconvert ! video/x-raw,format=I420 ! "
        f"x264enc tune=zerolatency speed-preset=ultrafast bitrate={int(bitrate_kbit_s)} key-int-max=30 ! "
        "video/x-h264,profile=baseline ! rtph264pay config-interval=1 pt=96 ! "
        f"udpsink host={host} port={int(port)} sync=false async=false"
    )


class RtpStreamer:
    """Pushes the newest annotated frame at `fps` into an OpenCV GStreamer writer. Raises GcsError at start() when
    GStreamer is missing or the pipeline does not open."""

    def __init__(
        self,
        config: RtpConfig,
        frame_source: Callable[[], np.ndarray | None],
        support: Callable[[], GStreamerSupport] = gstreamer_support,
        writer_factory: Callable[..., object] | None = None,
    ) -> None:
        self._cfg = config
        self._source = frame_source
        self._support = support
        self._writer_factory = writer_factory
        self._writer: object = None
        self._size: tuple[int, int] | None = None
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self.frames_sent = 0

    @property
    def uri(self) -> str:
        """What a receiver opens (QGroundControl: Video source "UDP h.264", port = config.port)."""
        return f"udp://0.0.0.0:{self._cfg.port}"

    def start(self) -> None:
        support = self._support()
        if not support.available:
            raise GcsError(f"RTP/H.264 video is unavailable: {support.reason}; use the MJPEG stream instead")
        self._thread = threading.Thread(target=self._run, name="gcs-rtp", daemon=True)
        self._thread.start()
        log.info("RTP/H.264 to %s:%d (%s)", self._cfg.host, self._cfg.port, support.reason)

    def _open(self, width_px: int, height_px: int) -> object:
        if self._writer_factory is not None:
            return self._writer_factory(width_px, height_px)
        import cv2

        writer = cv2.VideoWriter(
            rtp_pipeline(self._cfg.host, self._cfg.port, self._cfg.bitrate_kbit_s), cv2.CAP_GSTREAMER, 0,
            float(self._cfg.fps), (width_px, height_px), True,
        )
        if not writer.isOpened():
            raise GcsError("the GStreamer RTP pipeline did not open (are x264enc and rtph264pay installed?)")
        return writer

    def _run(self) -> None:
        period_s = 1.0 / self._cfg.fps
        while not self._stop.is_set():
            started = time.monotonic()
            frame = self._source()
            if frame is not None:
                height_px, width_px = frame.shape[:2]
                try:
                    if self._writer is None or self._size != (width_px, height_px):
                        self._release()
                        self._writer = self._open(width_px, height_px)
                        self._size = (width_px, height_px)
                    self._writer.write(frame)  # type: ignore[attr-defined]
                    self.frames_sent += 1
                except GcsError as exc:
                    log.error("RTP: %s; stopping the RTP stream", exc)
                    return
            self._stop.wait(max(0.0, period_s - (time.monotonic() - started)))

    def _release(self) -> None:
        if self._writer is not None:
            release = getattr(self._writer, "release", None)
            if release is not None:
                release()
            self._writer = None

    def stop(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=2.0)
        self._release()
