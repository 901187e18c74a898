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

from flight.follow_config import FollowConfig
from flight.frames import ned_to_body


def yaw_feedforward_deg_s(config: FollowConfig, los_rate_deg_s: float) -> float:
    """The yaw rate fed forward: follow mode, `yaw_feedforward` x the line of sight's measured rate (0 until it
    is measured); orbit, the orbit rate itself (the measured rate then is mostly our own orbiting, which is
    already in it; the PID removes what is left, a moving target's share included)."""
    if config.mode == "orbit":
        return config.orbit.rate_deg_s
    if not math.isfinite(los_rate_deg_s):
        return 0.0
    return config.gains.yaw_feedforward * los_rate_deg_s


def lateral_m_s(config: FollowConfig, target_vel_ne_m_s: tuple[float, float], yaw_deg: float) -> float:
    """right_m_s: 0 in follow mode; in orbit the circle's tangential speed plus `orbit.target_feedforward` x
    the target's estimated speed across our heading, within max_lateral_m_s. The tangential part alone is
    always within it: a config whose radius x rate exceeds the limit is refused (follow_config.orbit_problem)."""
    if config.mode != "orbit":
        return 0.0
    right = config.orbit.right_m_s
    tvn, tve = target_vel_ne_m_s
    if all(math.isfinite(v) for v in (tvn, tve, yaw_deg)):
        right += config.orbit.target_feedforward * ned_to_body(tvn, tve, yaw_deg)[1]
    limit = config.limits.max_lateral_m_s
    return min(limit, max(-limit, right))


__all__ = ["lateral_m_s", "yaw_feedforward_deg_s"]
