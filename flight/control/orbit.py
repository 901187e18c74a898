"""Orbit geometry for the follow controller (mode orbit): pure functions of the config and the controller's
estimates, no state of their own.

To circle a target at radius R with angular speed w (+ clockwise seen from above), the vehicle faces the target
and flies sideways at v = w R (to its left for a clockwise orbit) while yawing at w: the body-frame velocity then
turns with the heading and the path is a circle of radius v / w = R. The controller adds to this feed-forward
what it does in follow mode: the yaw PID's centring correction, the distance PID holding the range at R on the
range estimate, and the target's own motion (the circle moves with a moving target).
"""
from __future__ import annotations

import math
from dataclasses import replace

from flight.control.follow_config import FollowConfig
from flight.control.frames import ned_to_body
from flight.control.pid import PidGains, PidState, pid_step
from flight.control.types import VehicleState


def yaw_feedforward_deg_s(config: FollowConfig, los_rate_deg_s: float) -> float:
    """The yaw rate fed forward: follow mode, `yaw_feedforward` x the line of sight's measured rate (0 until it
    is measured); orbit, the orbit rate itself (the measured rate then is mostly our own orbiting, which is
    already in it; the PID removes what is left, a moving target's share included)."""
    if config.mode == "orbit":
        return config.orbit.rate_deg_s
    if not math.isfinite(los_rate_deg_s):
        return 0.0
    return config.gains.yaw_feedforward * los_rate_deg_s


def lateral_step(
    config: FollowConfig, pid: PidState, target_vel_ne_m_s: tuple[float, float], vehicle: VehicleState, dt_s: float
) -> tuple[PidState, float]:
    """(speed loop state, right_m_s): 0 in follow mode; in orbit the circle's tangential speed plus
    `orbit.target_feedforward` x the target's estimated speed across our heading, plus an integral correction of
    the vehicle's own right velocity (telemetry) towards that, all within max_lateral_m_s. The tangential part
    alone is always within it: a config whose radius x rate exceeds it is refused (follow_config.orbit_problem)."""
    if config.mode != "orbit":
        return pid, 0.0
    orbit, limit = config.orbit, config.limits.max_lateral_m_s
    desired = orbit.right_m_s
    tvn, tve = target_vel_ne_m_s
    if all(math.isfinite(v) for v in (tvn, tve, vehicle.yaw_deg)):
        desired += orbit.target_feedforward * ned_to_body(tvn, tve, vehicle.yaw_deg)[1]
    desired = min(limit, max(-limit, desired))
    vn, ve, _ = vehicle.ned_velocity_m_s
    actual = ned_to_body(vn, ve, vehicle.yaw_deg)[1] if all(map(math.isfinite, (vn, ve, vehicle.yaw_deg))) else math.nan
    gains = PidGains(kp=0.0, ki=orbit.speed_ki, i_limit=orbit.speed_i_limit_m_s)
    pid, correction, _ = pid_step(pid, gains, desired, actual, dt_s, -limit - desired, limit - desired)
    return pid, desired + correction


def distance_gains(config: FollowConfig) -> PidGains:
    """The distance loop's gains: follow mode's own; orbit adds `orbit.radius_ki` of integral action (the
    vehicle's velocity loop lags the turning setpoint and drifts outwards; see OrbitConfig.radius_ki)."""
    gains = config.gains.distance
    if config.mode != "orbit" or config.orbit.radius_ki <= gains.ki:
        return gains
    return replace(gains, ki=config.orbit.radius_ki)


__all__ = ["distance_gains", "lateral_step", "yaw_feedforward_deg_s"]
