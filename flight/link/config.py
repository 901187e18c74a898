"""The flight link's settings, stated once: a strict pydantic model (also the station file's `link:` section).

Limits live on the fields. A bad value raises `ConfigError` naming the key, the value and the allowed range in
the `flight.control.checks` format; `clamp_command` is the pure last-line clamp the link applies to every command.
"""
from __future__ import annotations

import math
import re
from collections.abc import Mapping
from types import MappingProxyType
from typing import Annotated, Any, Literal, get_args, get_origin

from pydantic import BaseModel, ConfigDict, Field, ValidationError, field_validator, model_validator

from flight.control.checks import check_choice, check_range
from flight.control.types import ConfigError, VelocityBodyCmd

Autopilot = Literal["px4", "ardupilot"]
Backend = Literal["mavsdk", "pymavlink"]
AUTOPILOTS: tuple[str, ...] = get_args(Autopilot)
BACKENDS: tuple[str, ...] = get_args(Backend)
DEFAULT_BACKEND: Mapping[str, str] = MappingProxyType({"px4": "mavsdk", "ardupilot": "pymavlink"})

# ArduPilot streams nothing until asked; these are the messages the link reads, at the rates it asks for.
DEFAULT_REQUEST_RATES_HZ: Mapping[str, float] = MappingProxyType(
    {
        "ATTITUDE": 20.0,
        "LOCAL_POSITION_NED": 10.0,
        "GLOBAL_POSITION_INT": 10.0,
        "SYS_STATUS": 2.0,
        "GPS_RAW_INT": 2.0,
        "BATTERY_STATUS": 1.0,
        "EXTENDED_SYS_STATE": 2.0,
        "HOME_POSITION": 0.5,
        "EKF_STATUS_REPORT": 2.0,
    }
)
_MESSAGE_NAME = re.compile(r"[A-Z0-9_]+")


class LinkConfig(BaseModel):
    """Everything the link needs besides the URL; strict (no '5' for 5.0, no 'yes' for true), frozen, no extras.

    `LinkConfig(...)`, `from_mapping` and `with_overrides` raise ConfigError; a station file validating its
    `link:` section through pydantic gets the same limits as ValidationError entries.
    """

    model_config = ConfigDict(strict=True, frozen=True, extra="forbid", allow_inf_nan=False, validate_default=True)

    # the stream's floor rate: re-sent at least this often (PX4 needs > 2 Hz)
    setpoint_rate_hz: float = Field(20.0, ge=2.5, le=200.0)
    # a fresh command is sent at once (and the floor timer restarts from it) instead of at the next tick:
    # saves up to one period of latency; the stream then runs at the command rate, capped below
    send_on_new_command: bool = True
    max_setpoint_rate_hz: float = Field(50.0, ge=2.5, le=200.0)  # cap on the stream with send_on_new_command
    # with send_on_new_command false: the fixed-rate ticks slide (1 ms a tick at most) to fall just after the
    # commands arrive, when they come at the stream's rate (flight.link.phase_lock): a steady stream, and a command
    # waits about phase_margin_ms for its tick instead of up to a period
    phase_lock: bool = False
    phase_margin_ms: float = Field(3.0, ge=0.0, le=50.0)
    command_timeout_s: float = Field(0.5, ge=0.02, le=2.5)  # a command older than this is replaced by hover
    # no HEARTBEAT for this long sets `events.link_lost` (60: the simulator scales it by 1/speedup)
    link_loss_s: float = Field(1.5, ge=0.1, le=60.0)
    # last-line clamps; the defaults are the conservative ones a station file without them flies; the upper
    # limits match the controller's own envelope (flight.control.safety.SafetyLimits)
    max_forward_m_s: float = Field(5.0, ge=0.0, le=30.0)  # clamp on forward speed
    max_backward_m_s: float = Field(3.0, ge=0.0, le=30.0)  # clamp on backward speed
    max_lateral_m_s: float = Field(3.0, ge=0.0, le=30.0)  # clamp on |right| speed
    max_vertical_m_s: float = Field(1.0, ge=0.0, le=10.0)  # clamp on |down| speed
    max_yawspeed_deg_s: float = Field(60.0, ge=0.0, le=360.0)  # clamp on |yaw rate|
    ardupilot_hold_mode: Literal["BRAKE", "LOITER"] = "BRAKE"  # the mode stop_follow switches ArduPilot to
    # MAVLink message name -> Hz asked of ArduPilot
    request_rates_hz: dict[str, Annotated[float, Field(ge=0.0, le=200.0)]] = Field(
        default_factory=lambda: dict(DEFAULT_REQUEST_RATES_HZ))
    # HEARTBEAT rate asked of the autopilot (both): a mode change shows within one period (0 = keep its 1 Hz)
    heartbeat_rate_hz: float = Field(10.0, ge=0.0, le=50.0)
    history_s: float = Field(5.0, ge=0.1, le=600.0)  # how far back link.history keeps states
    sysid: int = Field(245, ge=1, le=255)  # our MAVLink system id (245: ground station range)
    compid: int = Field(190, ge=1, le=255)  # our MAVLink component id (190: MAV_COMP_ID_MISSIONPLANNER)
    # wait this long for the first HEARTBEAT (and, in the app, for telemetry): 30 s lets a station started
    # together with the vehicle wait for its boot; a quick failure is one `connect_timeout_s` away
    connect_timeout_s: float = Field(30.0, ge=0.1, le=600.0)
    command_ack_timeout_s: float = Field(1.0, ge=0.05, le=30.0)  # wait per try for a COMMAND_ACK
    command_retries: int = Field(2, ge=0, le=10)  # re-sends of an unanswered command before giving up
    mode_change_timeout_s: float = Field(3.0, ge=0.1, le=60.0)  # wait for the HEARTBEAT to show a new mode
    prime_setpoints: int = Field(5, ge=1, le=100)  # PX4: setpoints streamed before asking for OFFBOARD

    def __init__(self, **values: Any) -> None:
        try:
            super().__init__(**values)
        except ValidationError as exc:
            raise ConfigError(describe_errors(exc, type(self))) from None

    @field_validator("request_rates_hz")
    @classmethod
    def _message_names(cls, rates: dict[str, float]) -> dict[str, float]:
        for name in rates:
            if not _MESSAGE_NAME.fullmatch(name):
                raise ConfigError(f"link.request_rates_hz key {name!r} is not a MAVLink message name (A-Z, 0-9, _)")
        return rates

    @model_validator(mode="after")
    def _rate_order(self) -> LinkConfig:
        if self.max_setpoint_rate_hz < self.setpoint_rate_hz:
            raise ConfigError(
                f"link.max_setpoint_rate_hz={self.max_setpoint_rate_hz!r} is below link.setpoint_rate_hz="
                f"{self.setpoint_rate_hz!r}; allowed: at least setpoint_rate_hz"
            )
        if self.phase_lock and self.send_on_new_command:
            raise ConfigError("link.phase_lock=True needs link.send_on_new_command=False (a phase-locked stream "
                              "sends at its fixed rate only); allowed: one of the two")
        if self.phase_margin_ms >= 500.0 / self.setpoint_rate_hz:
            raise ConfigError(f"link.phase_margin_ms={self.phase_margin_ms!r} is out of range; allowed: below half "
                              f"the setpoint period ({500.0 / self.setpoint_rate_hz:.1f} ms)")
        return self

    @classmethod
    def from_mapping(cls, values: Mapping[str, Any]) -> LinkConfig:
        """Build from a YAML-style mapping; unknown keys are errors naming the allowed ones."""
        return cls(**dict(values))

    def with_overrides(self, **overrides: Any) -> LinkConfig:
        """A LinkConfig with some fields replaced (the `**limits` of `connect`), validated the same way."""
        return LinkConfig(**{**self.settings(), **overrides})

    def settings(self) -> dict[str, Any]:
        """The link settings as keyword arguments of LinkConfig (a subclass's extra fields left out)."""
        return {name: getattr(self, name) for name in LinkConfig.model_fields}


def describe_errors(exc: ValidationError, model: type[BaseModel], prefix: str = "link") -> str:
    """One line per problem of `exc`, in the `flight.control.checks` format: key, value, what is allowed."""
    return "; ".join(_describe(err, model, prefix) for err in exc.errors())


def _describe(err: Any, model: type[BaseModel], prefix: str) -> str:
    loc = tuple(str(part) for part in err.get("loc", ()))
    key = f"{prefix}.{'.'.join(loc)}" if loc else prefix
    value = err.get("input")
    if err["type"] == "extra_forbidden":
        return f"{prefix}: unknown key {key}={value!r}; allowed keys: {sorted(model.model_fields)}"
    if err["type"] == "value_error":
        return str(err["ctx"]["error"])
    info = model.model_fields.get(loc[0]) if loc else None
    if info is not None:
        annotation, metadata = info.annotation, list(info.metadata)
        if len(loc) == 2 and get_origin(annotation) is dict:  # a value of a mapping field (request_rates_hz)
            annotation, *metadata = get_args(get_args(annotation)[1])
        metadata = [m for meta in metadata for m in getattr(meta, "metadata", [meta])]  # Field(...) in Annotated
        bounds = {name: getattr(meta, name) for meta in metadata for name in ("ge", "le")
                  if getattr(meta, name, None) is not None}
        if annotation is bool:  # not check_choice: 1 == True would pass it
            return f"{key}={value!r} is not allowed; allowed one of [True, False]"
        try:
            if get_origin(annotation) is Literal:
                check_choice(key, value, get_args(annotation))
            elif len(bounds) == 2:
                check_range(key, value, bounds["ge"], bounds["le"], integer=annotation is int)
        except ConfigError as problem:
            return str(problem)
    return f"{key}={value!r} is not allowed; {err['msg']}"


def clamp_command(cmd: VelocityBodyCmd, config: LinkConfig) -> tuple[VelocityBodyCmd, bool]:
    """Clamp a command to the configured limits; NaN/inf components become 0. Returns (command, was_changed)."""

    def limit(value: float, lo: float, hi: float) -> float:
        if not math.isfinite(value):
            return 0.0
        return min(max(value, lo), hi)

    out = VelocityBodyCmd(
        forward_m_s=limit(cmd.forward_m_s, -config.max_backward_m_s, config.max_forward_m_s),
        right_m_s=limit(cmd.right_m_s, -config.max_lateral_m_s, config.max_lateral_m_s),
        down_m_s=limit(cmd.down_m_s, -config.max_vertical_m_s, config.max_vertical_m_s),
        yawspeed_deg_s=limit(cmd.yawspeed_deg_s, -config.max_yawspeed_deg_s, config.max_yawspeed_deg_s),
    )
    changed = not cmd.is_finite() or out != cmd
    return out, changed


__all__ = [
    "AUTOPILOTS",
    "BACKENDS",
    "DEFAULT_BACKEND",
    "DEFAULT_REQUEST_RATES_HZ",
    "Autopilot",
    "Backend",
    "LinkConfig",
    "clamp_command",
    "describe_errors",
]
