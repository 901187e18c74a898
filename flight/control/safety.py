"""The safety envelope every follow command passes through: speed and yaw-rate limits, slew (acceleration)
limits, a geofence around home and an altitude floor and ceiling. Pure: `apply_safety(...)` is a function.

Order, and why: non-finite values become 0; per-axis speed clamp; slew limit against the previous command; then
the hard envelope (altitude band, geofence), which may cut a command faster than the slew limit allows because
being outside the envelope is worse than a jerk; then a final clamp. The result is finite and within the
speed limits for any input, NaN and infinities included.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

from flight.control.checks import check_range
from flight.control.frames import body_to_ned, ned_to_body
from flight.control.types import ConfigError, VehicleState, VelocityBodyCmd


@dataclass(frozen=True)
class SafetyLimits:
    """Limits on the follow command. Speeds are magnitudes (>= 0); body axes as in VelocityBodyCmd."""

    max_forward_m_s: float = 8.0  # forward speed limit (positive forward_m_s)
    max_backward_m_s: float = 3.0  # backward speed limit (negative forward_m_s)
    max_lateral_m_s: float = 3.0  # |right_m_s| limit
    max_up_m_s: float = 2.0  # climb-rate limit (negative down_m_s)
    max_down_m_s: float = 1.5  # descent-rate limit (positive down_m_s)
    max_yaw_rate_deg_s: float = 60.0  # |yawspeed_deg_s| limit
    max_forward_accel_m_s2: float = 3.0  # slew limit of forward_m_s
    max_lateral_accel_m_s2: float = 3.0  # slew limit of right_m_s
    max_vertical_accel_m_s2: float = 2.0  # slew limit of down_m_s
    max_yaw_accel_deg_s2: float = 180.0  # slew limit of yawspeed_deg_s
    geofence_radius_m: float | None = 100.0  # max horizontal distance from home; None = no geofence
    altitude_floor_m: float = 2.0  # lowest relative altitude the command may take the vehicle to
    altitude_ceiling_m: float = 40.0  # highest relative altitude
    vertical_brake_s: float = 1.0  # near floor/ceiling, vertical speed <= remaining margin / this time
    max_slew_dt_s: float = 0.5  # the slew limiter credits at most this much time between two commands

    def __post_init__(self) -> None:
        self.validate("limits")

    def validate(self, prefix: str) -> None:
        for name, hi in (
            ("max_forward_m_s", 30.0),
            ("max_backward_m_s", 30.0),
            ("max_lateral_m_s", 30.0),
            ("max_up_m_s", 10.0),
            ("max_down_m_s", 10.0),
            ("max_yaw_rate_deg_s", 360.0),
        ):
            check_range(f"{prefix}.{name}", getattr(self, name), 0.0, hi)
        for name, lo, hi in (
            ("max_forward_accel_m_s2", 0.05, 30.0),
            ("max_lateral_accel_m_s2", 0.05, 30.0),
            ("max_vertical_accel_m_s2", 0.05, 30.0),
            ("max_yaw_accel_deg_s2", 1.0, 3600.0),
            ("altitude_floor_m", 0.0, 1000.0),
            ("altitude_ceiling_m", 0.5, 10000.0),
            ("vertical_brake_s", 0.05, 10.0),
            ("max_slew_dt_s", 0.01, 5.0),
        ):
            check_range(f"{prefix}.{name}", getattr(self, name), lo, hi)
        if self.geofence_radius_m is not None:
            check_range(f"{prefix}.geofence_radius_m", self.geofence_radius_m, 1.0, 100000.0)
        if self.altitude_ceiling_m <= self.altitude_floor_m:
            raise ConfigError(
                f"{prefix}.altitude_ceiling_m={self.altitude_ceiling_m!r} must be above "
                f"{prefix}.altitude_floor_m={self.altitude_floor_m!r}; allowed {self.altitude_floor_m}..10000.0"
            )

    def clamp_altitude(self, altitude_m: float) -> float:
        return min(self.altitude_ceiling_m, max(self.altitude_floor_m, altitude_m))


@dataclass(frozen=True)
class SafetyResult:
    """The command after the envelope, and which limits acted (empty when none did)."""

    cmd: VelocityBodyCmd
    limited: tuple[str, ...] = ()


def _finite(value: float) -> float:
    return value if isinstance(value, (int, float)) and math.isfinite(value) else 0.0


def _clamp(value: float, lo: float, hi: float) -> float:
    return min(hi, max(lo, value))


def clamp_to_limits(cmd: VelocityBodyCmd, limits: SafetyLimits) -> VelocityBodyCmd:
    """Per-axis speed clamp with non-finite values replaced by 0."""
    return VelocityBodyCmd(
        forward_m_s=_clamp(_finite(cmd.forward_m_s), -limits.max_backward_m_s, limits.max_forward_m_s),
        right_m_s=_clamp(_finite(cmd.right_m_s), -limits.max_lateral_m_s, limits.max_lateral_m_s),
        down_m_s=_clamp(_finite(cmd.down_m_s), -limits.max_up_m_s, limits.max_down_m_s),
        yawspeed_deg_s=_clamp(_finite(cmd.yawspeed_deg_s), -limits.max_yaw_rate_deg_s, limits.max_yaw_rate_deg_s),
    )


def within_limits(cmd: VelocityBodyCmd, limits: SafetyLimits, tol: float = 1e-9) -> bool:
    """True when the command is finite and inside the speed and yaw-rate limits."""
    return (
        cmd.is_finite()
        and -limits.max_backward_m_s - tol <= cmd.forward_m_s <= limits.max_forward_m_s + tol
        and abs(cmd.right_m_s) <= limits.max_lateral_m_s + tol
        and -limits.max_up_m_s - tol <= cmd.down_m_s <= limits.max_down_m_s + tol
        and abs(cmd.yawspeed_deg_s) <= limits.max_yaw_rate_deg_s + tol
    )


def _slew(value: float, previous: float, max_rate: float, dt_s: float) -> float:
    step = max_rate * dt_s
    return _clamp(value, previous - step, previous + step)


def apply_safety(
    cmd: VelocityBodyCmd,
    previous: VelocityBodyCmd,
    vehicle: VehicleState,
    limits: SafetyLimits,
    dt_s: float,
) -> SafetyResult:
    """Pass `cmd` through the envelope. `previous` is the last command that left this function, `dt_s` the time
    since then (non-finite or negative counts as 0: the command then stays at `previous`, within the hard limits)."""
    limited: list[str] = []
    raw = (cmd.forward_m_s, cmd.right_m_s, cmd.down_m_s, cmd.yawspeed_deg_s)
    if not all(isinstance(v, (int, float)) and math.isfinite(v) for v in raw):
        limited.append("non_finite")
    clamped = clamp_to_limits(cmd, limits)
    if any(abs(a - b) > 0.0 for a, b in zip(
        (_finite(v) for v in raw),
        (clamped.forward_m_s, clamped.right_m_s, clamped.down_m_s, clamped.yawspeed_deg_s),
    )):
        limited.append("speed")

    prev = clamp_to_limits(previous, limits)
    dt = _finite(dt_s)
    dt = _clamp(dt, 0.0, limits.max_slew_dt_s)
    forward = _slew(clamped.forward_m_s, prev.forward_m_s, limits.max_forward_accel_m_s2, dt)
    right = _slew(clamped.right_m_s, prev.right_m_s, limits.max_lateral_accel_m_s2, dt)
    down = _slew(clamped.down_m_s, prev.down_m_s, limits.max_vertical_accel_m_s2, dt)
    yawspeed = _slew(clamped.yawspeed_deg_s, prev.yawspeed_deg_s, limits.max_yaw_accel_deg_s2, dt)
    if (forward, right, down, yawspeed) != (
        clamped.forward_m_s, clamped.right_m_s, clamped.down_m_s, clamped.yawspeed_deg_s
    ):
        limited.append("slew")

    # Altitude band: near the floor (ceiling) the descent (climb) rate shrinks with the remaining margin; outside
    # the band only vertical motion back into it is allowed. Unknown altitude: no vertical motion at all.
    alt = vehicle.relative_alt_m
    if not (isinstance(alt, (int, float)) and math.isfinite(alt)):
        if down != 0.0:
            limited.append("altitude_unknown")
        down = 0.0
    else:
        max_descent = max(0.0, alt - limits.altitude_floor_m) / limits.vertical_brake_s
        max_climb = max(0.0, limits.altitude_ceiling_m - alt) / limits.vertical_brake_s
        bounded = _clamp(down, -max_climb, max_descent)
        if bounded != down:
            limited.append("altitude_floor" if down > 0 else "altitude_ceiling")
        down = bounded

    # Geofence: outside the radius, keep only the horizontal velocity component that points back towards home.
    if limits.geofence_radius_m is not None and (forward != 0.0 or right != 0.0):
        north, east, _ = vehicle.ned_position_m
        yaw = vehicle.yaw_deg
        if not all(isinstance(v, (int, float)) and math.isfinite(v) for v in (north, east, yaw)):
            limited.append("position_unknown")
            forward, right = 0.0, 0.0
        else:
            dist = vehicle.horizontal_distance_from_home_m
            if dist >= limits.geofence_radius_m:
                un, ue = north / dist, east / dist
                vn, ve = body_to_ned(forward, right, yaw)
                radial = vn * un + ve * ue  # > 0 = outwards
                inward = min(0.0, radial)
                forward, right = ned_to_body(inward * un, inward * ue, yaw)
                limited.append("geofence")

    final = clamp_to_limits(VelocityBodyCmd(forward, right, down, yawspeed), limits)
    return SafetyResult(cmd=final, limited=tuple(limited))


__all__ = ["SafetyLimits", "SafetyResult", "apply_safety", "clamp_to_limits", "within_limits"]
