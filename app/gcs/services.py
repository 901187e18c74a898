"""The ground-station services as threads of this process: camera component, MJPEG and RTP video, web page.

`gcs.process: false` starts them here in the control process; otherwise the ground-station process
(app/gcs/process.py) does. Imports the web stack (starlette, uvicorn) and pymavlink, so app.gcs loads this
module only when the services start here.
"""
from __future__ import annotations

import logging
import time

from app.gcs.camera_component import CameraComponent, VideoStreamInfo
from app.gcs.config import GcsConfig, GcsConfigError, GcsError
from app.gcs.mjpeg import MjpegEncoder
from app.gcs.rtp import RtpStreamer
from app.gcs.signing import apply_signing, load_signing_key
from app.gcs.station import GroundStation
from app.gcs.transport import open_transport
from app.gcs.web import WebServer
from app.operator import OperatorControl

log = logging.getLogger("app.gcs")  # the ground station logs under one name


def start_in_process(
    control: OperatorControl, config: GcsConfig, vehicle_mavlink: object | None = None
) -> GroundStation:
    """The ground-station services as threads of this process (`gcs.process: false`, and inside the
    ground-station process itself)."""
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
