"""Gimbal pitch control: keep the target vertically centred by pitching the camera, not the flight path.
More in docs/module_notes.md (flight.control.gimbal).
"""
from __future__ import annotations

import math
from dataclasses import dataclass, replace

from flight.control.checks import check_choice, check_range
from flight.control.types import CameraModel, ConfigError, Observation, VehicleState

GIMBAL_MODES = ("auto", "on", "off")
GIMBAL_LOST_S = 2.0  # no GIMBAL_DEVICE_ATTITUDE_STATUS this long: the gimbal is gone (the link falls back)
# GIMBAL_MANAGER_FLAGS / GIMBAL_DEVICE_FLAGS (same values in both enums)
FLAG_ROLL_LOCK = 4
FLAG_PITCH_LOCK = 8
FLAG_YAW_LOCK = 16
FLAG_YAW_IN_VEHICLE_FRAME = 32
FLAG_YAW_IN_EARTH_FRAME = 64


@dataclass(frozen=True)
class GimbalConfig:
    """How the application uses a gimbal (station `gimbal:`)."""

    enabled: str = "auto"  # auto: use a gimbal manager when one is found; on: refuse to follow without; off
    pitch_min_deg: float = -90.0  # never command below this (straight down = -90)
    pitch_max_deg: float = 10.0  # nor above this
    max_rate_deg_s: float = 30.0  # the setpoint moves at most this fast
    gain: float = 0.6  # fraction of a frame's vertical error corrected per frame (0..1)
    dead_band_deg: float = 0.3  # vertical errors below this are left alone

    def __post_init__(self) -> None:
        check_choice("gimbal.enabled", self.enabled, GIMBAL_MODES)
        check_range("gimbal.pitch_min_deg", self.pitch_min_deg, -180.0, 180.0)
        check_range("gimbal.pitch_max_deg", self.pitch_max_deg, -180.0, 180.0)
        if self.pitch_min_deg >= self.pitch_max_deg:
            raise ConfigError(f"gimbal.pitch_min_deg={self.pitch_min_deg:g} must be below "
                              f"gimbal.pitch_max_deg={self.pitch_max_deg:g}")
        check_range("gimbal.max_rate_deg_s", self.max_rate_deg_s, 0.1, 360.0)
        check_range("gimbal.gain", self.gain, 0.01, 1.0)
        check_range("gimbal.dead_band_deg", self.dead_band_deg, 0.0, 10.0)


@dataclass(frozen=True)
class GimbalInfo:
    """A gimbal manager found on the link (GIMBAL_MANAGER_INFORMATION): where it is and what it can do."""

    manager_compid: int  # the component that answers the gimbal manager commands (autopilot: 1)
    device_id: int  # gimbal_device_id: the device's component id, or 1-6 for a non-MAVLink gimbal
    pitch_min_deg: float
    pitch_max_deg: float
    yaw_min_deg: float = -180.0
    yaw_max_deg: float = 180.0
    cap_flags: int = 0


@dataclass(frozen=True)
class GimbalCmd:
    """A gimbal manager pitch/yaw setpoint (GIMBAL_MANAGER_SET_PITCHYAW): angles in degrees, yaw in vehicle frame."""

    pitch_deg: float
    yaw_deg: float = 0.0

    def is_finite(self) -> bool:
        return math.isfinite(self.pitch_deg) and math.isfinite(self.yaw_deg)


@dataclass(frozen=True)
class GimbalState:
    """What the gimbal controller remembers: the pitch it aims for and the setpoint it last gave."""

    target_pitch_deg: float = math.nan
    setpoint_pitch_deg: float = math.nan
    last_time_s: float = math.nan
    last_capture_s: float = math.nan  # capture time of the last frame used


def pitch_yaw_from_quaternion(q: tuple[float, float, float, float] | list[float]) -> tuple[float, float]:
    """(pitch_deg, yaw_deg) of a MAVLink attitude quaternion (w, x, y, z), Tait-Bryan Z-Y-X; pitch up positive."""
    w, x, y, z = (float(v) for v in q)
    sin_p = max(-1.0, min(1.0, 2.0 * (w * y - z * x)))
    yaw = math.degrees(math.atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z)))
    return math.degrees(math.asin(sin_p)), yaw


def quaternion_from_pitch_yaw(pitch_deg: float, yaw_deg: float) -> tuple[float, float, float, float]:
    """The (w, x, y, z) quaternion of zero roll, this pitch (up positive) and yaw (clockwise positive)."""
    p, y = math.radians(pitch_deg) / 2.0, math.radians(yaw_deg) / 2.0
    return (math.cos(p) * math.cos(y), -math.sin(p) * math.sin(y), math.sin(p) * math.cos(y),
            math.cos(p) * math.sin(y))


def pitch_limits(config: GimbalConfig, info: GimbalInfo | None) -> tuple[float, float]:
    """The tighter of the configured and the device's pitch range (deg)."""
    if info is None:
        return config.pitch_min_deg, config.pitch_max_deg
    lo = max(config.pitch_min_deg, info.pitch_min_deg)
    hi = min(config.pitch_max_deg, info.pitch_max_deg)
    return (lo, hi) if lo < hi else (info.pitch_min_deg, info.pitch_max_deg)


def clamp_pitch(cmd: GimbalCmd, lo_deg: float, hi_deg: float) -> tuple[GimbalCmd, bool]:
    """(cmd within [lo, hi], whether it changed); a non-finite pitch becomes the middle of the range."""
    pitch = cmd.pitch_deg if math.isfinite(cmd.pitch_deg) else 0.5 * (lo_deg + hi_deg)
    clamped = min(hi_deg, max(lo_deg, pitch))
    yaw = cmd.yaw_deg if math.isfinite(cmd.yaw_deg) else 0.0
    out = GimbalCmd(pitch_deg=clamped, yaw_deg=yaw)
    return out, out != cmd


def gimbal_active(vehicle: VehicleState) -> bool:
    """True while the vehicle state carries a gimbal attitude (reported, and not timed out by the link)."""
    return math.isfinite(vehicle.gimbal_pitch_deg)


def camera_through_gimbal(camera: CameraModel, vehicle: VehicleState) -> CameraModel:
    """The camera model with the fixed mount pitch replaced by the gimbal's reported pitch (unchanged without)."""
    if not gimbal_active(vehicle):
        return camera
    down = min(90.0, max(-90.0, -vehicle.gimbal_pitch_deg))
    return camera if down == camera.mount_pitch_down_deg else replace(camera, mount_pitch_down_deg=down)


def initial_gimbal_state(camera: CameraModel, vehicle: VehicleState) -> GimbalState:
    """Start from the pitch the gimbal reports (else the camera's mount pitch)."""
    pitch = vehicle.gimbal_pitch_deg if gimbal_active(vehicle) else -camera.mount_pitch_down_deg
    return GimbalState(target_pitch_deg=pitch, setpoint_pitch_deg=pitch)


def _usable(obs: Observation | None, state: GimbalState) -> bool:
    if obs is None or not obs.valid:
        return False
    x, y, w, h = obs.box_norm
    if not all(math.isfinite(v) for v in (x, y, w, h)) or w <= 0.0 or h <= 0.0:
        return False
    return not (math.isfinite(state.last_capture_s) and obs.capture_time_s <= state.last_capture_s)


def gimbal_step(
    state: GimbalState, obs: Observation | None, vehicle: VehicleState, camera: CameraModel, config: GimbalConfig,
    limits: tuple[float, float], now_s: float, score_threshold: float = 0.0,
) -> tuple[GimbalState, GimbalCmd]:
    """One gimbal tick: the new state and the pitch setpoint (yaw 0 in the vehicle frame: the vehicle yaws).

    `obs` is the newest observation (None: no new frame); frames below `score_threshold` are not used.
    `camera` is the station's camera (its mount pitch is not used: the gimbal's reported pitch is).
    """
    lo, hi = limits
    if not math.isfinite(state.setpoint_pitch_deg):
        state = initial_gimbal_state(camera, vehicle)
    target = state.target_pitch_deg
    capture = state.last_capture_s
    if _usable(obs, state) and obs is not None and obs.score >= score_threshold:
        _, y, _, h = obs.box_norm
        below_deg = camera.elevation_below_axis_deg(y + h / 2.0)
        if abs(below_deg) <= config.dead_band_deg:
            below_deg = 0.0
        measured = vehicle.gimbal_pitch_deg if gimbal_active(vehicle) else state.setpoint_pitch_deg
        target = measured - config.gain * below_deg
        capture = obs.capture_time_s
    target = min(hi, max(lo, target))
    dt = now_s - state.last_time_s if math.isfinite(state.last_time_s) and math.isfinite(now_s) else 0.0
    dt = max(0.0, dt)
    max_step = config.max_rate_deg_s * dt
    prev = min(hi, max(lo, state.setpoint_pitch_deg))
    setpoint = prev + min(max_step, max(-max_step, target - prev))
    new = GimbalState(target_pitch_deg=target, setpoint_pitch_deg=setpoint,
                      last_time_s=now_s if math.isfinite(now_s) else state.last_time_s, last_capture_s=capture)
    return new, GimbalCmd(pitch_deg=setpoint, yaw_deg=0.0)


__all__ = ["GIMBAL_LOST_S", "GIMBAL_MODES", "GimbalCmd", "GimbalConfig", "GimbalInfo", "GimbalState",
           "camera_through_gimbal", "clamp_pitch", "gimbal_active", "gimbal_step", "initial_gimbal_state",
           "pitch_limits", "pitch_yaw_from_quaternion", "quaternion_from_pitch_yaw"]
