"""Telemetry messages of the simulated autopilot, built from a snapshot of its state.

Pure: each builder maps a `Snapshot` to a pymavlink message (or None when the autopilot would not send it yet).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

from pymavlink.dialects.v20 import ardupilotmega as mav

from flight.sim.vehicle import VehicleTruth

EARTH_RADIUS_M = 6378137.0

# SYS_STATUS sensor bits the simulator reports (present and enabled always; health as the estimator allows)
SENSORS_BASE = (
    mav.MAV_SYS_STATUS_SENSOR_3D_GYRO
    | mav.MAV_SYS_STATUS_SENSOR_3D_ACCEL
    | mav.MAV_SYS_STATUS_SENSOR_3D_MAG
    | mav.MAV_SYS_STATUS_SENSOR_ABSOLUTE_PRESSURE
    | mav.MAV_SYS_STATUS_SENSOR_ANGULAR_RATE_CONTROL
    | mav.MAV_SYS_STATUS_SENSOR_ATTITUDE_STABILIZATION
    | mav.MAV_SYS_STATUS_SENSOR_YAW_POSITION
    | mav.MAV_SYS_STATUS_SENSOR_Z_ALTITUDE_CONTROL
    | mav.MAV_SYS_STATUS_SENSOR_XY_POSITION_CONTROL
    | mav.MAV_SYS_STATUS_SENSOR_MOTOR_OUTPUTS
    | mav.MAV_SYS_STATUS_AHRS
    | mav.MAV_SYS_STATUS_SENSOR_BATTERY
)
SENSOR_GPS = mav.MAV_SYS_STATUS_SENSOR_GPS
SENSOR_PREARM = mav.MAV_SYS_STATUS_PREARM_CHECK

# EKF_STATUS_REPORT flags (ArduPilot)
EKF_BEFORE_GPS = mav.EKF_ATTITUDE | mav.EKF_VELOCITY_VERT | mav.EKF_POS_VERT_ABS | mav.EKF_CONST_POS_MODE
EKF_USING_GPS = (
    mav.EKF_ATTITUDE
    | mav.EKF_VELOCITY_HORIZ
    | mav.EKF_VELOCITY_VERT
    | mav.EKF_POS_HORIZ_REL
    | mav.EKF_POS_HORIZ_ABS
    | mav.EKF_POS_VERT_ABS
    | mav.EKF_PRED_POS_HORIZ_REL
    | mav.EKF_PRED_POS_HORIZ_ABS
)


@dataclass(frozen=True)
class Snapshot:
    """Everything a telemetry message may report, at one instant of simulated time."""

    sim_time_s: float
    truth: VehicleTruth
    mav_autopilot: int
    base_mode: int
    custom_mode: int
    system_status: int
    gps_fix: bool  # GPS has a 3D fix
    position_valid: bool  # the estimator has a global position (EKF uses GPS)
    prearm_ok: bool  # what SYS_STATUS reports as the pre-arm check
    home_lat_deg: float
    home_lon_deg: float
    home_alt_m: float
    home_valid: bool
    landed_state: int
    battery_voltage_v: float
    battery_current_a: float
    battery_consumed_mah: float
    battery_energy_hj: float
    throttle_pct: int
    unix_time_offset_s: float  # sim time 0 expressed as Unix time (for SYSTEM_TIME / GPS time)

    @property
    def time_boot_ms(self) -> int:
        return int(self.sim_time_s * 1000.0) & 0xFFFFFFFF

    @property
    def time_usec(self) -> int:
        return int(self.sim_time_s * 1e6)

    def lat_lon_deg(self) -> tuple[float, float]:
        return ned_to_lat_lon(self.truth.north_m, self.truth.east_m, self.home_lat_deg, self.home_lon_deg)


def ned_to_lat_lon(north_m: float, east_m: float, lat0_deg: float, lon0_deg: float) -> tuple[float, float]:
    """Flat-earth offset from a reference point: good to centimetres over the few kilometres a sim flies."""
    lat = lat0_deg + math.degrees(north_m / EARTH_RADIUS_M)
    lon = lon0_deg + math.degrees(east_m / (EARTH_RADIUS_M * math.cos(math.radians(lat0_deg))))
    return lat, lon


def lat_lon_to_ne(lat_deg: float, lon_deg: float, lat0_deg: float, lon0_deg: float) -> tuple[float, float]:
    north = math.radians(lat_deg - lat0_deg) * EARTH_RADIUS_M
    east = math.radians(lon_deg - lon0_deg) * EARTH_RADIUS_M * math.cos(math.radians(lat0_deg))
    return north, east


def _yaw_rad_signed(yaw_deg: float) -> float:
    y = math.radians(yaw_deg % 360.0)
    return y - 2 * math.pi if y > math.pi else y


def heartbeat(s: Snapshot) -> mav.MAVLink_message:
    return mav.MAVLink_heartbeat_message(
        mav.MAV_TYPE_QUADROTOR, s.mav_autopilot, s.base_mode, s.custom_mode, s.system_status, 3
    )


def sys_status(s: Snapshot) -> mav.MAVLink_message:
    present = SENSORS_BASE | SENSOR_GPS | SENSOR_PREARM
    health = SENSORS_BASE | (SENSOR_GPS if s.gps_fix else 0) | (SENSOR_PREARM if s.prearm_ok else 0)
    return mav.MAVLink_sys_status_message(
        present,
        present,
        health,
        250,
        int(s.battery_voltage_v * 1000),
        int(s.battery_current_a * 100),
        round(s.truth.battery_frac * 100),
        0,
        0,
        0,
        0,
        0,
        0,
    )


def gps_raw_int(s: Snapshot) -> mav.MAVLink_message:
    t = s.truth
    if not s.gps_fix:
        return mav.MAVLink_gps_raw_int_message(
            s.time_usec, mav.GPS_FIX_TYPE_NO_FIX, 0, 0, 0, 9999, 9999, 0, 0, 0
        )
    lat, lon = s.lat_lon_deg()
    ground_speed = math.hypot(t.vn_m_s, t.ve_m_s)
    cog = math.degrees(math.atan2(t.ve_m_s, t.vn_m_s)) % 360.0 if ground_speed > 0.2 else t.yaw_deg
    return mav.MAVLink_gps_raw_int_message(
        s.time_usec,
        mav.GPS_FIX_TYPE_3D_FIX,
        int(lat * 1e7),
        int(lon * 1e7),
        int((s.home_alt_m - t.down_m) * 1000),
        80,
        120,
        int(ground_speed * 100),
        int(cog * 100) % 36000,
        12,
        int((s.home_alt_m - t.down_m + 47.0) * 1000),
        300,
        500,
        100,
        0,
        0,
    )


def global_position_int(s: Snapshot) -> mav.MAVLink_message | None:
    if not s.position_valid:
        return None
    t = s.truth
    lat, lon = s.lat_lon_deg()
    return mav.MAVLink_global_position_int_message(
        s.time_boot_ms,
        int(lat * 1e7),
        int(lon * 1e7),
        int((s.home_alt_m - t.down_m) * 1000),
        int(-t.down_m * 1000),
        int(t.vn_m_s * 100),
        int(t.ve_m_s * 100),
        int(t.vd_m_s * 100),
        int(t.yaw_deg * 100) % 36000,
    )


def local_position_ned(s: Snapshot) -> mav.MAVLink_message | None:
    if not s.position_valid:
        return None
    t = s.truth
    return mav.MAVLink_local_position_ned_message(
        s.time_boot_ms, t.north_m, t.east_m, t.down_m, t.vn_m_s, t.ve_m_s, t.vd_m_s
    )


def attitude(s: Snapshot) -> mav.MAVLink_message:
    t = s.truth
    return mav.MAVLink_attitude_message(
        s.time_boot_ms,
        math.radians(t.roll_deg),
        math.radians(t.pitch_deg),
        _yaw_rad_signed(t.yaw_deg),
        0.0,
        0.0,
        math.radians(t.yaw_rate_deg_s),
    )


def attitude_quaternion(s: Snapshot) -> mav.MAVLink_message:
    t = s.truth
    r, p, y = math.radians(t.roll_deg) / 2, math.radians(t.pitch_deg) / 2, math.radians(t.yaw_deg) / 2
    cr, sr, cp, sp, cy, sy = math.cos(r), math.sin(r), math.cos(p), math.sin(p), math.cos(y), math.sin(y)
    q = (
        cr * cp * cy + sr * sp * sy,
        sr * cp * cy - cr * sp * sy,
        cr * sp * cy + sr * cp * sy,
        cr * cp * sy - sr * sp * cy,
    )
    return mav.MAVLink_attitude_quaternion_message(
        s.time_boot_ms, *q, 0.0, 0.0, math.radians(t.yaw_rate_deg_s)
    )


def altitude(s: Snapshot) -> mav.MAVLink_message | None:
    if not s.position_valid:
        return None
    alt_rel = -s.truth.down_m
    amsl = s.home_alt_m + alt_rel
    return mav.MAVLink_altitude_message(s.time_usec, amsl, amsl, -s.truth.down_m, alt_rel, math.nan, alt_rel)


def extended_sys_state(s: Snapshot) -> mav.MAVLink_message:
    return mav.MAVLink_extended_sys_state_message(mav.MAV_VTOL_STATE_UNDEFINED, s.landed_state)


def home_position(s: Snapshot) -> mav.MAVLink_message | None:
    if not s.home_valid:
        return None
    return mav.MAVLink_home_position_message(
        int(s.home_lat_deg * 1e7),
        int(s.home_lon_deg * 1e7),
        int(s.home_alt_m * 1000),
        0.0,
        0.0,
        0.0,
        (1.0, 0.0, 0.0, 0.0),
        0.0,
        0.0,
        0.0,
        s.time_usec,
    )


def battery_status(s: Snapshot) -> mav.MAVLink_message:
    # Cell count unknown to the receiver: the total goes in the first cell, the rest are UINT16_MAX (spec).
    voltages = [min(65534, int(s.battery_voltage_v * 1000))] + [65535] * 9
    return mav.MAVLink_battery_status_message(
        0,
        mav.MAV_BATTERY_FUNCTION_ALL,
        mav.MAV_BATTERY_TYPE_LIPO,
        2500,
        voltages,
        int(s.battery_current_a * 100),
        int(s.battery_consumed_mah),
        int(s.battery_energy_hj),
        round(s.truth.battery_frac * 100),
    )


def vfr_hud(s: Snapshot) -> mav.MAVLink_message:
    t = s.truth
    gs = math.hypot(t.vn_m_s, t.ve_m_s)
    return mav.MAVLink_vfr_hud_message(
        gs, gs, int(t.yaw_deg) % 360, s.throttle_pct, s.home_alt_m - t.down_m, -t.vd_m_s
    )


def system_time(s: Snapshot) -> mav.MAVLink_message:
    return mav.MAVLink_system_time_message(int((s.unix_time_offset_s + s.sim_time_s) * 1e6), s.time_boot_ms)


def ekf_status_report(s: Snapshot) -> mav.MAVLink_message:
    flags = EKF_USING_GPS if s.position_valid else EKF_BEFORE_GPS
    return mav.MAVLink_ekf_status_report_message(flags, 0.02, 0.03, 0.02, 0.05, 0.0, 0.0)


def power_status(s: Snapshot) -> mav.MAVLink_message:
    return mav.MAVLink_power_status_message(5000, 5000, 0)


BUILDERS: dict[int, Callable[[Snapshot], mav.MAVLink_message | None]] = {
    mav.MAVLINK_MSG_ID_HEARTBEAT: heartbeat,
    mav.MAVLINK_MSG_ID_SYS_STATUS: sys_status,
    mav.MAVLINK_MSG_ID_GPS_RAW_INT: gps_raw_int,
    mav.MAVLINK_MSG_ID_GLOBAL_POSITION_INT: global_position_int,
    mav.MAVLINK_MSG_ID_LOCAL_POSITION_NED: local_position_ned,
    mav.MAVLINK_MSG_ID_ATTITUDE: attitude,
    mav.MAVLINK_MSG_ID_ATTITUDE_QUATERNION: attitude_quaternion,
    mav.MAVLINK_MSG_ID_ALTITUDE: altitude,
    mav.MAVLINK_MSG_ID_EXTENDED_SYS_STATE: extended_sys_state,
    mav.MAVLINK_MSG_ID_HOME_POSITION: home_position,
    mav.MAVLINK_MSG_ID_BATTERY_STATUS: battery_status,
    mav.MAVLINK_MSG_ID_VFR_HUD: vfr_hud,
    mav.MAVLINK_MSG_ID_SYSTEM_TIME: system_time,
    mav.MAVLINK_MSG_ID_EKF_STATUS_REPORT: ekf_status_report,
    mav.MAVLINK_MSG_ID_POWER_STATUS: power_status,
}
