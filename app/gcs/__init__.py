"""Ground-station integration: the MAVLink camera component (select the target from QGroundControl), video out
(MJPEG over HTTP always, RTP/H.264 when OpenCV has GStreamer) and the web operator page.

The application wires it with one call and stops it on exit::

    from app.gcs import GcsConfig, start_ground_station
    gcs = start_ground_station(control, GcsConfig.from_dict(station.get("gcs")), vehicle_mavlink=conn_or_None)
    ...                       # gcs.web_url, gcs.web_port, gcs.mavlink_address, gcs.rtp_error
    gcs.stop()

`control` implements app.operator.OperatorControl (the pipeline). By default (`gcs.process: true`) the services
run in a process of their own (app/gcs/process.py: statuses and operator calls over pipes, frames through shared
memory), so none of their Python runs on the control loop's interpreter. `vehicle_mavlink` is the vehicle's
pymavlink mavutil connection when the camera component should also answer there (`mavlink.on_vehicle_link: true`,
which needs `gcs.process: false`); the application keeps reading that connection, the component sees its
messages through `message_hooks`.
Raises GcsConfigError / GcsError (with the reason) before anything is left running.
"""
from __future__ import annotations

import logging
import time
from typing import Any

from app.gcs.config import GcsConfig, GcsConfigError, GcsError
from app.gcs.process import GroundStationProcess, start_process
from app.operator import OperatorControl

log = logging.getLogger(__name__)

__all__ = ["GcsConfig", "GcsConfigError", "GcsError", "GroundStation", "GroundStationProcess", "start_ground_station",
           "start_in_process"]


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


def start_ground_station(
    control: OperatorControl, config: GcsConfig, vehicle_mavlink: object | None = None
) -> GroundStation | GroundStationProcess:
    """Start the configured ground-station services against `control`: in a process of their own
    (`gcs.process: true`, app/gcs/process.py) or as threads of this one; see the module docstring."""
    if not isinstance(config, GcsConfig):
        raise GcsConfigError(f"start_ground_station needs a GcsConfig, got {type(config).__name__}")
    if config.process:
        return start_process(control, config)
    return start_in_process(control, config, vehicle_mavlink)


def start_in_process(
    control: OperatorControl, config: GcsConfig, vehicle_mavlink: object | None = None
) -> GroundStation:
    """The ground-station services as threads of this process (`gcs.process: false`, and inside the
    ground-station process itself)."""
    from app.gcs.camera_component import CameraComponent, VideoStreamInfo
    from app.gcs.mjpeg import MjpegEncoder
    from app.gcs.rtp import RtpStreamer
    from app.gcs.transport import open_transport
    from app.gcs.web import WebServer

    if not isinstance(config, GcsConfig):
        raise GcsConfigError(f"start_ground_station needs a GcsConfig, got {type(config).__name__}")
    started_s = time.monotonic()
    gcs = GroundStation()
    try:
        gcs.encoder = MjpegEncoder(control.latest_annotated_frame, config.video.mjpeg_quality,
                                   config.video.mjpeg_max_fps)
        video_info = None
        if config.video.rtp.enabled:
            rtp = RtpStreamer(config.video.rtp, control.latest_annotated_frame)
            try:
                rtp.start()
                gcs.rtp = rtp
                status = control.status()
                video_info = VideoStreamInfo(rtp.uri, status.frame_width_px, status.frame_height_px,
                                             config.video.rtp.fps, config.video.rtp.bitrate_kbit_s)
            except GcsError as exc:
                if config.video.rtp.required:
                    raise
                gcs.rtp_error = str(exc)
                log.warning("%s", exc)
        signing = config.mavlink.signing
        if signing.sign_vehicle_link:
            if vehicle_mavlink is None or not hasattr(vehicle_mavlink, "mav"):
                raise GcsConfigError("gcs.mavlink.signing.sign_vehicle_link=true but the vehicle link is not "
                                     "pymavlink (no mavutil connection was passed)")
            from app.gcs.signing import apply_signing, load_signing_key

            apply_signing(vehicle_mavlink.mav, load_signing_key(signing.key_file), signing.link_id)
            log.info("MAVLink 2 signing on for the vehicle link (key from %s)", signing.key_file)
        if config.mavlink.enabled:
            component = CameraComponent(control, config.mavlink, video_stream=video_info)
            if config.mavlink.gcs_url:
                transport = open_transport(config.mavlink.gcs_url)
                gcs._transports.append(transport)
                component.add_transport(transport)
            if config.mavlink.on_vehicle_link:
                if vehicle_mavlink is None:
                    raise GcsConfigError("gcs.mavlink.on_vehicle_link=true but the vehicle link is not pymavlink "
                                         "(no connection was passed); use gcs.mavlink.gcs_url instead")
                component.attach_vehicle_connection(vehicle_mavlink)
            component.start()
            gcs.component = component
        if config.web.enabled:
            web = WebServer(control, config.web, gcs.encoder, config.video.max_video_clients, gcs.extra_status)
            web.start()
            gcs.web = web
        gcs.encoder.start()
    except BaseException:
        for transport in gcs._transports:
            if gcs.component is None:
                transport.close()
        gcs.stop()
        raise
    log.info("ground station up in %.0f ms: web %s, MAVLink %s", (time.monotonic() - started_s) * 1000.0,
             gcs.web_url, config.mavlink.gcs_url if config.mavlink.enabled else "off")
    return gcs
