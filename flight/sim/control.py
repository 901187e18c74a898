"""Pure control pieces of the simulated autopilot: setpoint decoding and the position/velocity target laws.

No clocks or sockets: each function maps (vehicle truth, request) to a target, so every case is a table row.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from pymavlink.dialects.v20 import ardupilotmega as mav

from flight.control.frames import body_to_ned
from flight.control.history import wrap_deg
from flight.sim.telemetry import lat_lon_to_ne
from flight.sim.vehicle import VehicleTruth, VelocityTarget

POS_GAIN_1_S = 1.0  # position-hold P gain: m/s of velocity target per m of error
YAW_GAIN_1_S = 2.0  # yaw-target P gain: deg/s per deg of error
MAX_AUTO_YAW_RATE_DEG_S = 60.0

IGNORE_POS = 0b111
IGNORE_VEL = 0b111 << 3
IGNORE_ACC = 0b111 << 6
IGNORE_YAW = 1 << 10
IGNORE_YAW_RATE = 1 << 11

BODY_FRAMES = (mav.MAV_FRAME_BODY_NED, mav.MAV_FRAME_BODY_OFFSET_NED)
GLOBAL_FRAMES = (
    mav.MAV_FRAME_GLOBAL_INT,
    mav.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
    mav.MAV_FRAME_GLOBAL,
    mav.MAV_FRAME_GLOBAL_RELATIVE_ALT,
)
RELATIVE_ALT_FRAMES = (mav.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, mav.MAV_FRAME_GLOBAL_RELATIVE_ALT)

Axis3 = tuple[float | None, float | None, float | None]


@dataclass(frozen=True)
class Target:
    """A position/velocity/yaw target in local NED (None = that part not commanded), and when it arrived."""

    pos: Axis3
    vel: Axis3
    yaw_deg: float | None
    yaw_rate_deg_s: float | None
    time_s: float

    @property
    def has_velocity(self) -> bool:
        return any(v is not None for v in self.vel)


def _usable(mask: int) -> bool:
    nothing = IGNORE_POS | IGNORE_VEL | IGNORE_YAW | IGNORE_YAW_RATE
    return (mask & nothing) != nothing  # acceleration-only or empty targets are not flown


def _finite(*values: float | None) -> bool:
    return all(v is None or math.isfinite(v) for v in values)


def decode_local(
    frame: int,
    mask: int,
    xyz: tuple[float, float, float],
    vxyz: tuple[float, float, float],
    yaw_rad: float,
    yaw_rate_rad_s: float,
    truth: VehicleTruth,
    time_s: float,
    yaw_relative_in_body: bool,
) -> Target | None:
    """SET_POSITION_TARGET_LOCAL_NED -> Target. Frames: LOCAL_NED, LOCAL_OFFSET_NED, BODY_NED, BODY_OFFSET_NED.

    Body frames rotate horizontal vectors by the current heading (level); offset frames add to the current
    position. `yaw_relative_in_body` is ArduPilot's rule that a yaw target in a body frame is relative.
    """
    if not _usable(mask):
        return None
    body = frame in BODY_FRAMES
    offs = [None if mask & (1 << i) else float(xyz[i]) for i in range(3)]
    if frame == mav.MAV_FRAME_LOCAL_NED:
        pos = offs
    else:
        dn, de = offs[0] or 0.0, offs[1] or 0.0
        if body:
            dn, de = body_to_ned(dn, de, truth.yaw_deg)
        current = (truth.north_m, truth.east_m, truth.down_m)
        delta = (dn, de, offs[2] or 0.0)
        pos = [None if offs[i] is None else current[i] + delta[i] for i in range(3)]
    vel = [None if mask & (1 << (3 + i)) else float(vxyz[i]) for i in range(3)]
    if body and (vel[0] is not None or vel[1] is not None):
        vel[0], vel[1] = body_to_ned(vel[0] or 0.0, vel[1] or 0.0, truth.yaw_deg)
    yaw = None if mask & IGNORE_YAW else math.degrees(yaw_rad)
    if yaw is not None and body and yaw_relative_in_body:
        yaw = truth.yaw_deg + yaw
    yaw_rate = None if mask & IGNORE_YAW_RATE else math.degrees(yaw_rate_rad_s)
    if not _finite(*pos, *vel, yaw, yaw_rate):
        return None
    return Target(tuple(pos), tuple(vel), yaw, yaw_rate, time_s)


def decode_global(
    frame: int,
    mask: int,
    lat_int: int,
    lon_int: int,
    alt_m: float,
    vxyz: tuple[float, float, float],
    yaw_rad: float,
    yaw_rate_rad_s: float,
    home: tuple[float, float, float],
    time_s: float,
) -> Target | None:
    """SET_POSITION_TARGET_GLOBAL_INT -> Target; `home` is (lat_deg, lon_deg, alt_m AMSL), the NED origin."""
    if frame not in GLOBAL_FRAMES or not _usable(mask):
        return None
    north, east = lat_lon_to_ne(lat_int * 1e-7, lon_int * 1e-7, home[0], home[1])
    down = -(alt_m if frame in RELATIVE_ALT_FRAMES else alt_m - home[2])
    raw = (north, east, down)
    pos = tuple(None if mask & (1 << i) else raw[i] for i in range(3))
    vel = tuple(None if mask & (1 << (3 + i)) else float(vxyz[i]) for i in range(3))
    yaw = None if mask & IGNORE_YAW else math.degrees(yaw_rad)
    yaw_rate = None if mask & IGNORE_YAW_RATE else math.degrees(yaw_rate_rad_s)
    if not _finite(*pos, *vel, yaw, yaw_rate):
        return None
    return Target(pos, vel, yaw, yaw_rate, time_s)


def goto(
    truth: VehicleTruth,
    point: tuple[float, float, float],
    speed_m_s: float,
    up_m_s: float,
    down_m_s: float,
    yaw_rate_deg_s: float = 0.0,
) -> VelocityTarget:
    """P control towards a point: horizontal speed capped at speed_m_s (0 = uncapped), vertical at up/down."""
    vn = POS_GAIN_1_S * (point[0] - truth.north_m)
    ve = POS_GAIN_1_S * (point[1] - truth.east_m)
    h = math.hypot(vn, ve)
    if h > speed_m_s > 0:
        vn, ve = vn * speed_m_s / h, ve * speed_m_s / h
    vd = max(-up_m_s, min(down_m_s, POS_GAIN_1_S * (point[2] - truth.down_m)))
    return VelocityTarget(vn, ve, vd, yaw_rate_deg_s)


def track(truth: VehicleTruth, target: Target) -> VelocityTarget:
    """Fly a Target: per axis position (with velocity feed-forward) or velocity; an axis not commanded holds
    (zero velocity). Yaw rate wins over a yaw target; neither = keep the heading."""
    current = (truth.north_m, truth.east_m, truth.down_m)
    v = []
    for i in range(3):
        feed_forward = target.vel[i] or 0.0
        if target.pos[i] is not None:
            v.append(feed_forward + POS_GAIN_1_S * (target.pos[i] - current[i]))
        else:
            v.append(feed_forward)
    if target.yaw_rate_deg_s is not None:
        yaw_rate = target.yaw_rate_deg_s
    elif target.yaw_deg is not None:
        yaw_rate = YAW_GAIN_1_S * wrap_deg(target.yaw_deg - truth.yaw_deg)
        yaw_rate = max(-MAX_AUTO_YAW_RATE_DEG_S, min(MAX_AUTO_YAW_RATE_DEG_S, yaw_rate))
    else:
        yaw_rate = 0.0
    return VelocityTarget(v[0], v[1], v[2], yaw_rate)
