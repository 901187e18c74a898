"""Ground-station settings (`GcsConfig`): the MAVLink camera component, the video outputs and the web page.

Strict: unknown keys, wrong types and out-of-range values are `GcsConfigError`s naming the key, the value and
the allowed range. Secrets (the MAVLink signing key, the web token) are only ever read from files named here.
"""
from __future__ import annotations

import ipaddress
from pathlib import Path
from typing import Annotated, Any

from pydantic import BaseModel, ConfigDict, Field, ValidationError, field_validator, model_validator

from app.errors import GcsConfigError, GcsError
from app.gcs.transport import parse_url
from app.problems import describe_problems

LOOPBACK_ONLY_BIND = ("127.0.0.1", "localhost", "::1")


class _Strict(BaseModel):
    # strict like the rest of the station file: '5' is not 5 and 'yes' is not true; paths and id lists are read
    # from YAML strings and lists (strict=False on those fields only)
    model_config = ConfigDict(extra="forbid", frozen=True, validate_default=True, strict=True, allow_inf_nan=False)


class SigningConfig(_Strict):
    """MAVLink 2 message signing of the camera component's links."""

    key_file: Path | None = Field(None, strict=False)  # file holding the 32-byte secret (raw, 64 hex chars, or a passphrase line)
    require_signed_commands: bool = True  # with a key: unsigned / badly signed commands are dropped and logged
    link_id: int = Field(default=0, ge=0, le=255)  # MAVLink signing link id of our outgoing packets
    sign_vehicle_link: bool = False  # also sign what the application sends on its pymavlink vehicle connection

    @model_validator(mode="after")
    def _vehicle_needs_key(self) -> SigningConfig:
        if self.sign_vehicle_link and self.key_file is None:
            raise ValueError("sign_vehicle_link=true needs key_file (the key shared with the autopilot)")
        return self


class MavlinkConfig(_Strict):
    """The MAVLink camera component (MAV_TYPE_CAMERA) with rectangle and point tracking."""

    enabled: bool = True
    gcs_url: str | None = "udpout:127.0.0.1:14550"  # separate GCS link: udpin/udpout/tcpin/tcp:HOST:PORT; None = off
    on_vehicle_link: bool = False  # also serve the component on the vehicle link the application passes in
    system_id: int = Field(default=1, ge=1, le=255)  # normally the vehicle's system id (QGC groups cameras by it)
    component_id: int = Field(default=100, ge=1, le=255)  # MAV_COMP_ID_CAMERA
    # commands from any other system id are ignored and logged
    allowed_gcs_system_ids: tuple[Annotated[int, Field(ge=1, le=255)], ...] = Field((255,), strict=False)
    tracking_status_hz: float = Field(default=20.0, ge=0.0, le=50.0)  # CAMERA_TRACKING_IMAGE_STATUS rate, 0 = off
    max_tracking_status_hz: float = Field(default=50.0, gt=0.0, le=200.0)  # fastest SET_MESSAGE_INTERVAL accepted
    heartbeat_hz: float = Field(default=1.0, gt=0.0, le=10.0)
    min_box_px: int = Field(default=4, ge=1, le=1000)  # smaller selections are refused (MAV_RESULT_DENIED)
    follow_on_track: bool = False  # a successful TRACK_RECTANGLE / TRACK_POINT also starts follow (no confirm)
    signing: SigningConfig = SigningConfig()
    vendor_name: str = Field(default="followme", max_length=32)
    model_name: str = Field(default="SGDViT tracker", max_length=32)

    @field_validator("allowed_gcs_system_ids")
    @classmethod
    def _some_ids(cls, value: tuple[int, ...]) -> tuple[int, ...]:
        if not value:
            raise ValueError("needs at least one system id (1..255)")
        return value

    @field_validator("gcs_url")
    @classmethod
    def _url_form(cls, value: str | None) -> str | None:
        if value is None:
            return None

        parse_url(value)
        return value


class RtpConfig(_Strict):
    """RTP/H.264 over UDP (needs OpenCV built with GStreamer; checked at start)."""

    enabled: bool = False
    host: str = "127.0.0.1"  # where the RTP packets go (QGroundControl listens on UDP 5600)
    port: int = Field(default=5600, ge=1, le=65535)
    bitrate_kbit_s: int = Field(default=2000, ge=100, le=50000)
    fps: float = Field(default=30.0, gt=0.0, le=120.0)
    required: bool = False  # True: refuse to start when GStreamer is missing; False: warn and go on without RTP


class VideoConfig(_Strict):
    """MJPEG over HTTP (always, on the web server) and optional RTP."""

    mjpeg_quality: int = Field(default=80, ge=10, le=100)
    mjpeg_max_fps: float = Field(default=15.0, gt=0.0, le=60.0)
    max_video_clients: int = Field(default=8, ge=1, le=64)
    rtp: RtpConfig = RtpConfig()


class WebConfig(_Strict):
    """The web operator page: live video, drag-to-select, Follow / Stop / Abort, status panel."""

    enabled: bool = True
    bind: str = "127.0.0.1"  # any other address needs token_file
    port: int = Field(default=8080, ge=0, le=65535)  # 0 = any free port
    token_file: Path | None = Field(None, strict=False)  # file with the access token (first line); required off 127.0.0.1
    public_video: bool = False  # the video (and snapshot) need no token; control and status still do
    status_hz: float = Field(default=5.0, gt=0.0, le=30.0)  # most status pushes per second on /ws/status

    @field_validator("bind")
    @classmethod
    def _bind_is_address(cls, value: str) -> str:
        if value == "localhost":
            return value
        try:
            ipaddress.ip_address(value)
        except ValueError as exc:
            raise ValueError(f"{value!r} is not an IP address (or 'localhost')") from exc
        return value

    @property
    def needs_token(self) -> bool:
        """A token is checked when one is configured (always required off 127.0.0.1 / ::1 / localhost)."""
        return self.token_file is not None

    @model_validator(mode="after")
    def _token_off_loopback(self) -> WebConfig:
        if self.enabled and self.bind not in LOOPBACK_ONLY_BIND and self.token_file is None:
            raise ValueError(f"bind={self.bind!r} listens beyond 127.0.0.1 and needs web.token_file (an access token)")
        return self


class GcsConfig(_Strict):
    """Everything the ground-station integration needs (the `gcs:` section of a station file)."""

    mavlink: MavlinkConfig = MavlinkConfig()
    video: VideoConfig = VideoConfig()
    web: WebConfig = WebConfig()
    # true: the ground station runs in its own process (app/gcs/process.py), so the web server, the MJPEG
    # encoder and the MAVLink camera component never run Python on the control loop's interpreter; false: threads
    # of the control process (what sharing the vehicle's pymavlink connection needs)
    process: bool = True

    @model_validator(mode="after")
    def _vehicle_connection_in_process(self) -> GcsConfig:
        shared = [name for name, on in (("mavlink.on_vehicle_link", self.mavlink.enabled and self.mavlink.on_vehicle_link),
                                        ("mavlink.signing.sign_vehicle_link", self.mavlink.signing.sign_vehicle_link))
                  if on]
        if self.process and shared:
            raise ValueError(f"{' and '.join(shared)} (true) needs the vehicle's pymavlink connection, which lives "
                             "in the control process, and process: true runs the ground station in a process of its own. "
                             "Set gcs.process: false for these, or use mavlink.gcs_url (a link of its own)")
        return self

    @classmethod
    def from_dict(cls, data: dict[str, Any] | None) -> GcsConfig:
        """Validate a plain mapping (a YAML section); errors name key, value and allowed range."""
        try:
            return cls.model_validate(data or {})
        except ValidationError as exc:
            # the station file's one message format: key, value, what is allowed there
            raise GcsConfigError("; ".join(describe_problems(exc, cls, ("gcs",)))) from exc


def read_secret_file(path: Path, what: str) -> bytes:
    """The first line of a secret file, stripped; raises GcsError naming the file (never the secret)."""
    try:
        raw = Path(path).read_bytes()
    except OSError as exc:
        raise GcsError(f"cannot read the {what} file {path}: {exc.strerror or exc}") from exc
    line = raw.splitlines()[0].strip() if raw.strip() else b""
    if not line:
        raise GcsError(f"the {what} file {path} is empty")
    return line


