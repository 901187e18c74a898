"""Pure control laws of the simulated autopilot: setpoint frames and type masks, position and yaw targets."""

from __future__ import annotations

import math

import pytest

from flight.sim import control
from flight.sim.vehicle import VehicleTruth
from tests.flight.sim.test_sim_support import mav

VEL_YAWRATE = control.IGNORE_POS | control.IGNORE_ACC | control.IGNORE_YAW  # velocity + yaw rate
POS_ONLY = control.IGNORE_VEL | control.IGNORE_ACC | control.IGNORE_YAW | control.IGNORE_YAW_RATE
EAST = VehicleTruth(north_m=10.0, east_m=-5.0, down_m=-3.0, yaw_deg=90.0, armed=True)


@pytest.mark.parametrize(
    ("frame", "vel", "expected_ne"),
    [
        (mav.MAV_FRAME_BODY_NED, (2.0, 0.0, 0.0), (0.0, 2.0)),  # forward while facing east = east
        (mav.MAV_FRAME_BODY_OFFSET_NED, (0.0, 1.0, 0.0), (-1.0, 0.0)),  # right while facing east = south
        (mav.MAV_FRAME_LOCAL_NED, (2.0, 0.0, 0.0), (2.0, 0.0)),  # NED is not rotated
        (mav.MAV_FRAME_LOCAL_OFFSET_NED, (0.0, 2.0, 0.0), (0.0, 2.0)),
    ],
)
def test_sim_velocity_setpoint_frames(frame, vel, expected_ne):
    target = control.decode_local(frame, VEL_YAWRATE, (0, 0, 0), vel, 0.0, math.radians(20), EAST, 1.0, True)
    assert target.pos == (None, None, None)
    assert target.vel[0] == pytest.approx(expected_ne[0], abs=1e-9)
    assert target.vel[1] == pytest.approx(expected_ne[1], abs=1e-9)
    assert target.yaw_rate_deg_s == pytest.approx(20.0) and target.yaw_deg is None
    command = control.track(EAST, target)
    assert command.yaw_rate_deg_s == pytest.approx(20.0) and command.vd_m_s == 0.0


@pytest.mark.parametrize(
    ("frame", "xyz", "expected"),
    [
        (mav.MAV_FRAME_LOCAL_NED, (1.0, 2.0, -4.0), (1.0, 2.0, -4.0)),
        (mav.MAV_FRAME_LOCAL_OFFSET_NED, (1.0, 2.0, -1.0), (11.0, -3.0, -4.0)),
        (mav.MAV_FRAME_BODY_OFFSET_NED, (5.0, 0.0, 0.0), (10.0, 0.0, -3.0)),  # 5 m ahead while facing east
    ],
)
def test_sim_position_setpoint_frames(frame, xyz, expected):
    target = control.decode_local(frame, POS_ONLY, xyz, (0, 0, 0), 0.0, 0.0, EAST, 0.0, True)
    assert target.pos == pytest.approx(expected)
    assert not target.has_velocity


def test_sim_masks_drop_what_is_ignored_and_reject_unusable_targets():
    accel_only = control.IGNORE_POS | control.IGNORE_VEL | control.IGNORE_YAW | control.IGNORE_YAW_RATE
    assert (
        control.decode_local(mav.MAV_FRAME_LOCAL_NED, accel_only, (0, 0, 0), (1, 1, 1), 0, 0, EAST, 0, True)
        is None
    )
    nan_vel = control.decode_local(
        mav.MAV_FRAME_LOCAL_NED, VEL_YAWRATE, (0, 0, 0), (math.nan, 0, 0), 0, 0, EAST, 0, 1
    )
    assert nan_vel is None
    vz_ignored = VEL_YAWRATE | (1 << 5)
    target = control.decode_local(
        mav.MAV_FRAME_LOCAL_NED, vz_ignored, (0, 0, 0), (1, 0, 9), 0, 0, EAST, 0, True
    )
    assert target.vel == (1.0, 0.0, None)
    assert control.track(EAST, target).vd_m_s == 0.0  # an axis not commanded holds


def test_sim_yaw_target_relative_in_body_frames_only_when_asked():
    yaw_only = control.IGNORE_POS | control.IGNORE_VEL | control.IGNORE_ACC | control.IGNORE_YAW_RATE
    ap = control.decode_local(
        mav.MAV_FRAME_BODY_NED, yaw_only, (0, 0, 0), (0, 0, 0), math.radians(30), 0, EAST, 0, True
    )
    px4 = control.decode_local(
        mav.MAV_FRAME_BODY_NED, yaw_only, (0, 0, 0), (0, 0, 0), math.radians(30), 0, EAST, 0, False
    )
    assert ap.yaw_deg == pytest.approx(120.0) and px4.yaw_deg == pytest.approx(30.0)
    turn = control.track(EAST, ap).yaw_rate_deg_s
    assert 0 < turn <= control.MAX_AUTO_YAW_RATE_DEG_S  # shortest way: clockwise
    back = control.track(EAST, px4).yaw_rate_deg_s
    assert back < 0  # from 90 to 30: counter-clockwise


def test_sim_global_target_relative_and_amsl_altitude():
    home = (47.0, 8.0, 500.0)
    lat_int, lon_int = int((47.0 + 9e-5) * 1e7), int(8.0 * 1e7)
    rel = control.decode_global(
        mav.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, POS_ONLY, lat_int, lon_int, 10.0, (0, 0, 0), 0, 0, home, 0.0
    )
    amsl = control.decode_global(
        mav.MAV_FRAME_GLOBAL_INT, POS_ONLY, lat_int, lon_int, 510.0, (0, 0, 0), 0, 0, home, 0.0
    )
    assert rel.pos[0] == pytest.approx(10.0, abs=0.05) and rel.pos[2] == pytest.approx(-10.0)
    assert amsl.pos == pytest.approx(rel.pos)
    assert control.decode_global(mav.MAV_FRAME_LOCAL_NED, POS_ONLY, 0, 0, 0, (0, 0, 0), 0, 0, home, 0) is None


def test_sim_goto_caps_horizontal_and_vertical_speed():
    here = VehicleTruth(down_m=-2.0)
    command = control.goto(here, (30.0, 40.0, -50.0), speed_m_s=5.0, up_m_s=1.5, down_m_s=1.0)
    assert math.hypot(command.vn_m_s, command.ve_m_s) == pytest.approx(5.0)
    assert command.vn_m_s / command.ve_m_s == pytest.approx(0.75)
    assert command.vd_m_s == pytest.approx(-1.5)
    near = control.goto(here, (0.2, 0.0, -2.0), speed_m_s=5.0, up_m_s=1.5, down_m_s=1.0)
    assert near.vn_m_s == pytest.approx(0.2 * control.POS_GAIN_1_S) and near.vd_m_s == 0.0
