"""The lead (target) estimate of the follow controller and the forward speed it implies: pure functions, no state
of their own (the controller keeps the track in its ControllerState).
More in docs/module_notes.md (flight.control.lead).
"""
from __future__ import annotations

import math

from flight.control.follow_config import FollowConfig, FollowGains
from flight.control.frames import ned_to_body
from flight.control.types import VehicleState

Track = tuple[tuple[float, float], tuple[float, float], int]  # (position NE m, velocity NE m/s, rejects in a row)
# the catch-up acts on all of the wanted speed once the target moves its way this fast (flight.control.lead.catch_up_m_s)
CATCH_UP_FULL_TARGET_M_S = 0.5


def _finite(*values: float) -> bool:
    return all(isinstance(v, (int, float)) and math.isfinite(v) for v in values)


def track_target(track: Track, fix: tuple[float, float], dt_s: float, range_m: float, gains: FollowGains) -> Track:
    """Alpha-beta filter (Benedict-Bordner gains) of the target's ground position, updated by one fix.

    A fix farther than max(target_jump_m, 20 % of the range) from the prediction is a box jump: ignored (the
    prediction stands); three in a row restart the track there."""
    (pn, pe), (vn, ve), rejects = track
    if not _finite(pn, pe) or not dt_s > 0.0:
        return fix, (0.0, 0.0), 0
    vn, ve = (vn, ve) if _finite(vn, ve) else (0.0, 0.0)
    pred_n, pred_e = pn + vn * dt_s, pe + ve * dt_s
    res_n, res_e = fix[0] - pred_n, fix[1] - pred_e
    if math.hypot(res_n, res_e) > max(gains.target_jump_m, 0.2 * range_m):
        if rejects + 1 >= 3:  # it really is there now: restart the track
            return fix, (0.0, 0.0), 0
        return (pred_n, pred_e), (vn, ve), rejects + 1
    alpha = 1.0 - math.exp(-dt_s / gains.target_filter_tau_s)
    beta = alpha * alpha / (2.0 - alpha)
    return (pred_n + alpha * res_n, pred_e + alpha * res_e), (vn + beta / dt_s * res_n, ve + beta / dt_s * res_e), 0


def target_los_speed_m_s(target_vel_ne_m_s: tuple[float, float], los_deg: float) -> float:
    """The target's estimated ground speed along the line of sight (away from us positive; NaN while unknown)."""
    tvn, tve = target_vel_ne_m_s
    if not _finite(tvn, tve, los_deg):
        return math.nan
    return tvn * math.cos(math.radians(los_deg)) + tve * math.sin(math.radians(los_deg))


def forward_feedforward_m_s(config: FollowConfig, target_vel_ne_m_s: tuple[float, float], los_deg: float) -> float:
    """`distance_feedforward` x the target's estimated ground speed along the line of sight (0 while unknown),
    within the forward / backward speed limits."""
    along = target_los_speed_m_s(target_vel_ne_m_s, los_deg)
    if not _finite(along):
        return 0.0
    limits = config.limits
    return min(limits.max_forward_m_s, max(-limits.max_backward_m_s, config.gains.distance_feedforward * along))


def own_forward_m_s(vehicle: VehicleState) -> float:
    """The vehicle's ground speed along its heading from telemetry (NaN when unknown)."""
    vn, ve, _ = vehicle.ned_velocity_m_s
    if not _finite(vn, ve, vehicle.yaw_deg):
        return math.nan
    return ned_to_body(vn, ve, vehicle.yaw_deg)[0]


def catch_up_m_s(config: FollowConfig, wanted_m_s: float, target_m_s: float, vehicle: VehicleState) -> float:
    """`catch_up_gain` x (the target's share of the wanted speed - own forward speed) while the vehicle is short of
    it, else 0; with the sign of `wanted_m_s` and limited so that wanted + it stays within the speed limits.

    The share: all of the wanted speed once the target itself moves that way at CATCH_UP_FULL_TARGET_M_S along the
    line of sight (`target_m_s`), in proportion below it (but at least the target's own speed), none when it
    moves the other way. A lagging velocity loop matters when the vehicle must keep up with the target's motion;
    a range correction alone (a still target, an estimate a little short at engage) is the distance PID's.
    Multiplying the whole wanted speed whatever the target did (issue 27) turned a small backward correction at
    engage, with the vehicle at rest (short = all of it), into 1 + catch_up_gain times it, which then rang."""
    own = own_forward_m_s(vehicle)
    if not _finite(own, wanted_m_s, target_m_s) or wanted_m_s * target_m_s <= 0.0:
        return 0.0
    weight = min(1.0, abs(target_m_s) / CATCH_UP_FULL_TARGET_M_S)
    share = math.copysign(min(abs(wanted_m_s), max(abs(target_m_s), weight * abs(wanted_m_s))), wanted_m_s)
    limits = config.limits
    short = share - own
    if wanted_m_s > 0.0:
        return min(max(0.0, config.gains.catch_up_gain * short), max(0.0, limits.max_forward_m_s - wanted_m_s))
    return max(min(0.0, config.gains.catch_up_gain * short), min(0.0, -limits.max_backward_m_s - wanted_m_s))


__all__ = [
    "CATCH_UP_FULL_TARGET_M_S", "Track", "catch_up_m_s", "forward_feedforward_m_s", "own_forward_m_s",
    "target_los_speed_m_s", "track_target",
]
