"""Kinematic multicopter: first-order velocity response with acceleration and yaw-rate limits.

Pure: `step(truth, target, params, dt_s) -> truth`. Used by the simulated autopilot and the closed-loop harness.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, replace

from flight.history import wrap_deg


@dataclass(frozen=True)
class VehicleParams:
    """Physical limits of the simulated multicopter."""

    velocity_tau_s: float = 0.35  # first-order time constant of the velocity loop
    max_accel_m_s2: float = 4.0  # horizontal acceleration limit
    max_vert_accel_m_s2: float = 2.5
    max_horizontal_speed_m_s: float = 12.0
    max_vertical_speed_m_s: float = 3.0
    yaw_tau_s: float = 0.15  # first-order time constant of the yaw-rate loop
    max_yaw_rate_deg_s: float = 120.0
    max_yaw_accel_deg_s2: float = 360.0
    battery_capacity_wh: float = 60.0
    battery_hover_power_w: float = 180.0
    battery_idle_power_w: float = 3.0
    battery_full_v: float = 16.8
    battery_empty_v: float = 13.6
    tilt_per_accel_deg: float = 5.7  # roll/pitch (deg) per m/s^2 of horizontal acceleration


@dataclass(frozen=True)
class VehicleTruth:
    """The simulated vehicle's true state; NED with z down, the ground at down_m = 0."""

    time_s: float = 0.0
    north_m: float = 0.0
    east_m: float = 0.0
    down_m: float = 0.0
    vn_m_s: float = 0.0
    ve_m_s: float = 0.0
    vd_m_s: float = 0.0
    yaw_deg: float = 0.0  # heading in [0, 360)
    yaw_rate_deg_s: float = 0.0
    roll_deg: float = 0.0
    pitch_deg: float = 0.0
    armed: bool = False
    battery_frac: float = 1.0

    @property
    def altitude_m(self) -> float:
        return -self.down_m

    @property
    def in_air(self) -> bool:
        return self.armed and self.down_m < -0.05


@dataclass(frozen=True)
class VelocityTarget:
    """What the autopilot's velocity controller is asked for, in NED, plus a yaw rate (clockwise positive)."""

    vn_m_s: float = 0.0
    ve_m_s: float = 0.0
    vd_m_s: float = 0.0
    yaw_rate_deg_s: float = 0.0


def body_to_ned(forward_m_s: float, right_m_s: float, yaw_deg: float) -> tuple[float, float]:
    """Rotate a level body-frame horizontal velocity into north/east."""
    psi = math.radians(yaw_deg)
    c, s = math.cos(psi), math.sin(psi)
    return forward_m_s * c - right_m_s * s, forward_m_s * s + right_m_s * c


def ned_to_body(vn_m_s: float, ve_m_s: float, yaw_deg: float) -> tuple[float, float]:
    """Rotate north/east into level body forward/right."""
    psi = math.radians(yaw_deg)
    c, s = math.cos(psi), math.sin(psi)
    return vn_m_s * c + ve_m_s * s, -vn_m_s * s + ve_m_s * c


def _clamp(value: float, limit: float) -> float:
    return max(-limit, min(limit, value))


def _finite_or_zero(value: float) -> float:
    return value if math.isfinite(value) else 0.0


def step(truth: VehicleTruth, target: VelocityTarget, params: VehicleParams, dt_s: float) -> VehicleTruth:
    """Advance the vehicle by dt_s. A disarmed vehicle on the ground does not move."""
    if dt_s <= 0:
        return truth
    if not truth.armed:
        target = VelocityTarget()
    vn_t = _finite_or_zero(target.vn_m_s)
    ve_t = _finite_or_zero(target.ve_m_s)
    vd_t = _clamp(_finite_or_zero(target.vd_m_s), params.max_vertical_speed_m_s)
    speed = math.hypot(vn_t, ve_t)
    if speed > params.max_horizontal_speed_m_s:
        vn_t, ve_t = vn_t * params.max_horizontal_speed_m_s / speed, ve_t * params.max_horizontal_speed_m_s / speed

    # First-order response, then clip the acceleration (horizontal as a vector).
    alpha = min(1.0, dt_s / params.velocity_tau_s)
    an = (vn_t - truth.vn_m_s) * alpha / dt_s
    ae = (ve_t - truth.ve_m_s) * alpha / dt_s
    ad = (vd_t - truth.vd_m_s) * alpha / dt_s
    a_h = math.hypot(an, ae)
    if a_h > params.max_accel_m_s2:
        an, ae = an * params.max_accel_m_s2 / a_h, ae * params.max_accel_m_s2 / a_h
    ad = _clamp(ad, params.max_vert_accel_m_s2)
    vn = truth.vn_m_s + an * dt_s
    ve = truth.ve_m_s + ae * dt_s
    vd = truth.vd_m_s + ad * dt_s

    north = truth.north_m + 0.5 * (truth.vn_m_s + vn) * dt_s
    east = truth.east_m + 0.5 * (truth.ve_m_s + ve) * dt_s
    down = truth.down_m + 0.5 * (truth.vd_m_s + vd) * dt_s
    if down >= 0.0:  # the ground
        down = 0.0
        vd = min(vd, 0.0)
        if down == 0.0 and not (vd < 0):
            vn, ve = 0.0, 0.0

    yr_t = _clamp(_finite_or_zero(target.yaw_rate_deg_s), params.max_yaw_rate_deg_s)
    if down == 0.0 and truth.down_m == 0.0:
        yr_t = 0.0  # no yawing while sitting on the ground
    beta = min(1.0, dt_s / params.yaw_tau_s)
    yaw_acc = _clamp((yr_t - truth.yaw_rate_deg_s) * beta / dt_s, params.max_yaw_accel_deg_s2)
    yaw_rate = truth.yaw_rate_deg_s + yaw_acc * dt_s
    yaw = (truth.yaw_deg + 0.5 * (truth.yaw_rate_deg_s + yaw_rate) * dt_s) % 360.0

    # Tilt follows acceleration, expressed in the body frame (pitch forward negative, as in aviation).
    a_fwd, a_right = ned_to_body(an, ae, yaw)
    pitch = -params.tilt_per_accel_deg * a_fwd
    roll = params.tilt_per_accel_deg * a_right

    airborne = down < -0.05
    power = params.battery_hover_power_w if (truth.armed and airborne) else params.battery_idle_power_w
    battery = max(0.0, truth.battery_frac - power * dt_s / 3600.0 / params.battery_capacity_wh)

    return replace(
        truth,
        time_s=truth.time_s + dt_s,
        north_m=north,
        east_m=east,
        down_m=down,
        vn_m_s=vn,
        ve_m_s=ve,
        vd_m_s=vd,
        yaw_deg=yaw,
        yaw_rate_deg_s=yaw_rate,
        roll_deg=roll,
        pitch_deg=pitch,
        battery_frac=battery,
    )


def battery_voltage_v(truth: VehicleTruth, params: VehicleParams) -> float:
    return params.battery_empty_v + (params.battery_full_v - params.battery_empty_v) * truth.battery_frac


__all__ = [
    "VehicleParams",
    "VehicleTruth",
    "VelocityTarget",
    "body_to_ned",
    "ned_to_body",
    "step",
    "battery_voltage_v",
    "wrap_deg",
]
