"""Value types shared across flight/: commands, vehicle state, observations, camera model (and, re-exported,
the error tree of flight.control.errors).

Units are in the names (`_m`, `_m_s`, `_deg`, `_deg_s`, `_s`); frames too (`ned_`, `body_`). Knows nothing of images or torch.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

from flight.control.checks import check_range
from flight.control.errors import (  # noqa: F401 - re-exported: the error tree lived here first
    BadUrl,
    CommandRejected,
    ConfigError,
    FlightError,
    FlightLinkError,
    LinkLost,
    LinkTimeout,
)


# --- commands -----------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class VelocityBodyCmd:
    """Body-frame velocity setpoint, as MAVSDK's VelocityBodyYawspeed.

    forward/right/down in m/s in the vehicle's body frame (heading-aligned, level); yawspeed positive = clockwise
    seen from above (heading increases).
    """

    forward_m_s: float = 0.0
    right_m_s: float = 0.0
    down_m_s: float = 0.0
    yawspeed_deg_s: float = 0.0

    def is_finite(self) -> bool:
        return all(math.isfinite(v) for v in (self.forward_m_s, self.right_m_s, self.down_m_s, self.yawspeed_deg_s))

    def is_zero(self) -> bool:
        return self.forward_m_s == 0.0 and self.right_m_s == 0.0 and self.down_m_s == 0.0 and self.yawspeed_deg_s == 0.0


ZERO_CMD = VelocityBodyCmd()


# --- vehicle state ------------------------------------------------------------------------------------------
class FlightMode:
    """Autopilot-neutral flight-mode names used in VehicleState.flight_mode."""

    UNKNOWN = "UNKNOWN"
    MANUAL = "MANUAL"
    STABILIZE = "STABILIZE"
    ALTCTL = "ALTCTL"  # PX4 altitude / ArduPilot ALT_HOLD
    POSCTL = "POSCTL"  # PX4 position control
    HOLD = "HOLD"  # PX4 AUTO.LOITER (hold)
    LOITER = "LOITER"  # ArduPilot LOITER
    BRAKE = "BRAKE"
    OFFBOARD = "OFFBOARD"
    GUIDED = "GUIDED"
    TAKEOFF = "TAKEOFF"
    LAND = "LAND"
    RTL = "RTL"
    MISSION = "MISSION"


@dataclass(frozen=True)
class VehicleState:
    """One telemetry snapshot. `time_s` is the receiver's monotonic clock when the snapshot was taken."""

    time_s: float
    ned_position_m: tuple[float, float, float] = (math.nan, math.nan, math.nan)
    ned_velocity_m_s: tuple[float, float, float] = (math.nan, math.nan, math.nan)
    roll_deg: float = math.nan
    pitch_deg: float = math.nan
    yaw_deg: float = math.nan  # heading, 0 = north, clockwise positive, in [0, 360)
    relative_alt_m: float = math.nan
    flight_mode: str = FlightMode.UNKNOWN
    armed: bool = False
    in_air: bool = False
    battery_remaining_frac: float = math.nan  # 0..1
    battery_voltage_v: float = math.nan
    gps_fix_type: int = 0  # GPS_FIX_TYPE (3 = 3D)
    num_satellites: int = 0
    home_valid: bool = False
    home_lat_deg: float = math.nan
    home_lon_deg: float = math.nan
    home_alt_m: float = math.nan
    position_valid: bool = False
    # gimbal attitude (GIMBAL_DEVICE_ATTITUDE_STATUS), MAVLink gimbal v2 convention: pitch from the horizon, up
    # positive; yaw from the heading, clockwise positive. NaN without a gimbal (or once it stopped reporting).
    gimbal_pitch_deg: float = math.nan
    gimbal_yaw_deg: float = math.nan

    @property
    def horizontal_distance_from_home_m(self) -> float:
        # Local NED has its origin at the EKF origin, which both autopilots place at home on the ground.
        n, e, _ = self.ned_position_m
        return math.hypot(n, e)


# --- perception -> control ----------------------------------------------------------------------------------
@dataclass(frozen=True)
class Observation:
    """A tracker result as the controller sees it: box in normalized image coordinates (0..1, top-left + size)."""

    box_norm: tuple[float, float, float, float]  # x, y, w, h as fractions of image width / height
    score: float
    capture_time_s: float  # monotonic time the frame was captured (same clock as VehicleState.time_s)
    valid: bool = True  # False when the tracker reported a failed frame


@dataclass(frozen=True)
class CameraModel:
    """Pinhole camera fixed to the body, looking forward, tilted down by `mount_pitch_down_deg`."""

    hfov_deg: float = 80.0
    vfov_deg: float = 50.0
    width_px: int = 640
    height_px: int = 360
    mount_pitch_down_deg: float = 30.0  # 0 = looking at the horizon, 90 = straight down

    def __post_init__(self) -> None:
        check_range("camera.hfov_deg", self.hfov_deg, 1.0, 179.0)
        check_range("camera.vfov_deg", self.vfov_deg, 1.0, 179.0)
        check_range("camera.width_px", self.width_px, 1, 100000, integer=True)
        check_range("camera.height_px", self.height_px, 1, 100000, integer=True)
        check_range("camera.mount_pitch_down_deg", self.mount_pitch_down_deg, -90.0, 90.0)

    @property
    def fx_px(self) -> float:
        return (self.width_px / 2.0) / math.tan(math.radians(self.hfov_deg) / 2.0)

    @property
    def fy_px(self) -> float:
        return (self.height_px / 2.0) / math.tan(math.radians(self.vfov_deg) / 2.0)

    def bearing_deg(self, x_norm: float) -> float:
        """Horizontal angle of a normalized image column from the optical axis (right positive)."""
        x_px = (x_norm - 0.5) * self.width_px
        return math.degrees(math.atan2(x_px, self.fx_px))

    def elevation_below_axis_deg(self, y_norm: float) -> float:
        """Vertical angle of a normalized image row below the optical axis (down positive)."""
        y_px = (y_norm - 0.5) * self.height_px
        return math.degrees(math.atan2(y_px, self.fy_px))
