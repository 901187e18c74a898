"""The handle on ground-station services running as threads of this process: `stop()` ends them all.

Light on purpose (no web or MAVLink imports), so that app.gcs can name it without loading the services.
"""
from __future__ import annotations

import logging
from typing import Any

log = logging.getLogger("app.gcs")  # the ground station logs under one name


class GroundStation:
    """Handle on the running ground-station services; `stop()` ends them all (idempotent)."""

    def __init__(self) -> None:
        self.component: Any = None  # CameraComponent or None
        self.web: Any = None  # WebServer or None
        self.encoder: Any = None  # MjpegEncoder
        self.rtp: Any = None  # RtpStreamer or None
        self.rtp_error: str | None = None  # why RTP is not streaming, when it was asked for
        self._transports: list[Any] = []
        self._stopped = False

    @property
    def web_url(self) -> str | None:
        return self.web.url if self.web is not None else None

    @property
    def web_port(self) -> int | None:
        return self.web.port if self.web is not None else None

    @property
    def mavlink_address(self) -> tuple[str, int] | None:
        """Local address of the own GCS link's socket (for udpin/tcpin with port 0, the port chosen)."""
        return self._transports[0].local_address if self._transports else None

    def extra_status(self) -> dict[str, Any]:
        data: dict[str, Any] = {"rtp": "streaming" if self.rtp is not None else (self.rtp_error or "off")}
        if self.component is not None:
            age = self.component.gcs_heartbeat_age_s()
            interval = self.component.status_interval_s
            data["mavlink_gcs_heartbeat_age_s"] = age
            data["tracking_status_hz"] = (1.0 / interval) if interval else 0.0
        return data

    def stop(self) -> None:
        if self._stopped:
            return
        self._stopped = True
        for part in (self.web, self.component, self.rtp, self.encoder):
            if part is not None:
                try:
                    part.stop()
                except Exception:
                    log.exception("ground station: stopping %s failed", type(part).__name__)
        log.info("ground station stopped")

    def __enter__(self) -> GroundStation:  # noqa: PYI034 - py310 target: no typing.Self
        return self

    def __exit__(self, *_exc: object) -> None:
        self.stop()
