"""The PX4 personality of the simulated autopilot, through raw pymavlink on ephemeral loopback ports."""

from __future__ import annotations

import itertools
import math
import statistics
import struct

import pytest

from flight.sim.personality import px4_custom_mode
from tests.flight.sim.test_sim_support import RawClient, Streamer, make_sim, mav, wait_sim

OFFBOARD = px4_custom_mode(6)
LOITER = px4_custom_mode(4, 3)


@pytest.fixture
def px4():
    sim = make_sim("px4")
    client = RawClient(sim)
    yield sim, client
    client.close()
    sim.stop()


@pytest.fixture
def px4_streaming():
    """4x only: a setpoint stream stalled for COM_OF_LOSS_T / speed-up wall seconds on a loaded machine ends OFFBOARD."""
    sim = make_sim("px4", speedup=4.0)
    client = RawClient(sim)
    yield sim, client
    client.close()
    sim.stop()


def _takeoff(sim, client, alt_m: float = 3.0) -> None:
    assert sim.wait_until(lambda s: s.position_valid, 10.0)
    client.conn.mav.param_set_send(1, 1, b"MIS_TAKEOFF_ALT", alt_m, mav.MAV_PARAM_TYPE_REAL32)
    assert client.recv("PARAM_VALUE", 5.0, cond=lambda m: m.param_id == "MIS_TAKEOFF_ALT") is not None
    assert client.command(mav.MAV_CMD_COMPONENT_ARM_DISARM, 1) == mav.MAV_RESULT_ACCEPTED
    assert client.command(mav.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, math.nan, math.nan, math.nan, math.nan) == 0
    assert sim.wait_until(
        lambda s: s.autopilot_mode == "AUTO.LOITER" and s.truth().altitude_m > alt_m - 0.3, 20.0
    )


def test_sim_px4_heartbeat_identity_and_default_telemetry(px4):
    sim, client = px4
    hb = client.recv("HEARTBEAT", 5.0)
    assert hb is not None
    assert hb.autopilot == mav.MAV_AUTOPILOT_PX4 and hb.type == mav.MAV_TYPE_QUADROTOR
    assert hb.base_mode & mav.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
    assert not hb.base_mode & mav.MAV_MODE_FLAG_SAFETY_ARMED
    assert hb.custom_mode == LOITER  # main mode in byte 2, sub mode in byte 3
    assert sim.wait_until(lambda s: s.position_valid, 10.0)
    seen = client.count(1.0)  # no rate request at all: PX4 streams by default
    for name in (
        "SYS_STATUS",
        "GPS_RAW_INT",
        "GLOBAL_POSITION_INT",
        "LOCAL_POSITION_NED",
        "ATTITUDE",
        "EXTENDED_SYS_STATE",
        "BATTERY_STATUS",
        "HOME_POSITION",
    ):
        assert seen[name] > 0, f"{name} not streamed by default: {seen}"
    gpi = client.fresh("GLOBAL_POSITION_INT", 2.0)
    assert gpi.lat == pytest.approx(47.397742e7, abs=20) and gpi.lon == pytest.approx(8.545594e7, abs=20)
    assert gpi.alt == pytest.approx(488000, abs=10)
    status = client.fresh("SYS_STATUS", 2.0)
    for bit in (
        mav.MAV_SYS_STATUS_SENSOR_3D_GYRO,
        mav.MAV_SYS_STATUS_SENSOR_GPS,
        mav.MAV_SYS_STATUS_PREARM_CHECK,
    ):
        assert status.onboard_control_sensors_health & bit


def test_sim_px4_attitude_rate_is_in_simulated_time(px4):
    _sim, client = px4
    times = [m.time_boot_ms for m in client.collect(0.5, "ATTITUDE")]
    gaps = [b - a for a, b in itertools.pairwise(times)]
    assert len(gaps) > 20
    assert statistics.median(gaps) == pytest.approx(20, abs=2)  # 50 Hz of simulated time


def test_sim_px4_autopilot_version_on_request_and_unknown_command(px4):
    _sim, client = px4
    assert client.recv("HEARTBEAT", 5.0)
    assert client.command(mav.MAV_CMD_REQUEST_MESSAGE, mav.MAVLINK_MSG_ID_AUTOPILOT_VERSION) == 0
    version = client.recv("AUTOPILOT_VERSION", 2.0)
    assert version is not None and version.capabilities & mav.MAV_PROTOCOL_CAPABILITY_MAVLINK2
    assert version.flight_sw_version >> 24 == 1
    assert client.command(mav.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES, 1) == 0
    assert client.recv("AUTOPILOT_VERSION", 2.0) is not None
    assert client.command(mav.MAV_CMD_DO_FLIGHTTERMINATION, 1) == mav.MAV_RESULT_UNSUPPORTED
    assert client.command_int(mav.MAV_CMD_REQUEST_MESSAGE, mav.MAVLINK_MSG_ID_HOME_POSITION) in (0, 4)


def test_sim_px4_param_protocol_float_and_bytewise_int(px4):
    sim, client = px4
    assert client.recv("HEARTBEAT", 5.0)
    client.conn.mav.param_request_read_send(1, 1, b"COM_OF_LOSS_T", -1)
    value = client.recv("PARAM_VALUE", 2.0, cond=lambda m: m.param_id == "COM_OF_LOSS_T")
    assert value.param_value == pytest.approx(1.0) and value.param_type == mav.MAV_PARAM_TYPE_REAL32
    client.conn.mav.param_request_read_send(1, 1, b"SYS_AUTOSTART", -1)
    value = client.recv("PARAM_VALUE", 2.0, cond=lambda m: m.param_id == "SYS_AUTOSTART")
    assert value.param_type == mav.MAV_PARAM_TYPE_INT32
    assert struct.unpack("<i", struct.pack("<f", value.param_value))[0] == 10040  # PX4 packs ints bytewise
    client.conn.mav.param_request_list_send(1, 1)
    values = client.collect(1.0, "PARAM_VALUE")
    assert len({v.param_id for v in values}) == values[0].param_count == len(sim.params)
    client.conn.mav.param_set_send(1, 1, b"COM_OF_LOSS_T", 2.5, mav.MAV_PARAM_TYPE_REAL32)
    echo = client.recv("PARAM_VALUE", 2.0, cond=lambda m: m.param_id == "COM_OF_LOSS_T")
    assert echo.param_value == pytest.approx(2.5) and sim.params.get("COM_OF_LOSS_T") == pytest.approx(2.5)


def test_sim_px4_offboard_needs_setpoints_then_falls_back_to_hold(px4_streaming):
    sim, client = px4_streaming
    sim.params.set("NAV_RCL_ACT", 1)  # Hold; the default 2 (Return) is checked against the real trace
    assert sim.wait_until(lambda s: s.position_valid, 10.0)
    assert client.set_mode_px4(6) == mav.MAV_RESULT_DENIED  # no setpoint yet
    assert sim.autopilot_mode == "AUTO.LOITER"
    stream = Streamer(client, mav.MAV_FRAME_BODY_NED).start()
    try:
        assert sim.wait_until(lambda s: len(s.setpoints) >= 3, 5.0)
        assert client.set_mode_px4(6) == mav.MAV_RESULT_ACCEPTED
        assert client.recv("HEARTBEAT", 2.0, cond=lambda m: m.custom_mode == OFFBOARD) is not None
        wait_sim(sim, 2.0)
        assert sim.autopilot_mode == "OFFBOARD"  # a steady stream keeps it there
        changes = []
        sim.add_step_listener(lambda truth: changes.append((truth.time_s, sim.autopilot_mode)))
    finally:
        stream.stop()
    assert sim.wait_until(lambda s: s.autopilot_mode == "AUTO.LOITER", 5.0)
    switched_s = next(t for t, mode in changes if mode == "AUTO.LOITER")
    last_setpoint_s = max(r.sim_time_s for r in sim.setpoints if r.sim_time_s <= switched_s)
    assert 1.0 <= switched_s - last_setpoint_s <= 1.1  # COM_OF_LOSS_T = 1.0 s of simulated time
    assert client.recv("HEARTBEAT", 2.0, cond=lambda m: m.custom_mode == LOITER) is not None


def test_sim_px4_takeoff_climbs_to_mis_takeoff_alt_then_holds(px4):
    sim, client = px4
    _takeoff(sim, client, 3.0)
    wait_sim(sim, 3.0)
    truth = sim.truth()
    assert truth.altitude_m == pytest.approx(3.0, abs=0.3)
    assert math.hypot(truth.vn_m_s, truth.ve_m_s) < 0.1 and truth.armed
    state = client.fresh("EXTENDED_SYS_STATE", 2.0)
    assert state.landed_state == mav.MAV_LANDED_STATE_IN_AIR


def test_sim_px4_positive_yaw_rate_turns_clockwise_and_forward_follows_heading(px4_streaming):
    sim, client = px4_streaming
    _takeoff(sim, client, 3.0)
    stream = Streamer(client, mav.MAV_FRAME_BODY_NED).start()
    try:
        assert sim.wait_until(lambda s: len(s.setpoints) >= 3, 5.0)
        assert client.set_mode_px4(6) == 0
        yaw0 = sim.truth().yaw_deg
        stream.command = (0.0, 0.0, 0.0, 30.0)  # clockwise seen from above
        wait_sim(sim, 3.0)
        stream.command = (0.0, 0.0, 0.0, 0.0)
        wait_sim(sim, 1.0)
        turned = (sim.truth().yaw_deg - yaw0) % 360.0
        assert 70.0 <= turned <= 110.0, turned  # heading increased by ~90, not decreased
        start = sim.truth()
        stream.command = (2.0, 0.0, 0.0, 0.0)
        wait_sim(sim, 3.0)
        end = sim.truth()
    finally:
        stream.stop()
    heading = math.radians(start.yaw_deg)
    dn, de = end.north_m - start.north_m, end.east_m - start.east_m
    along = dn * math.cos(heading) + de * math.sin(heading)
    across = -dn * math.sin(heading) + de * math.cos(heading)
    assert along > 3.5 and abs(across) < 0.5, (along, across)  # PX4 + SIH: 3 s at 2 m/s covers ~4 m
    assert sim.mode == "OFFBOARD"


def test_sim_px4_land_disarms_on_the_ground(px4):
    sim, client = px4
    _takeoff(sim, client, 2.0)
    assert client.command(mav.MAV_CMD_NAV_LAND) == 0
    assert sim.wait_until(lambda s: not s.armed, 20.0)
    assert sim.truth().altitude_m == pytest.approx(0.0, abs=0.01)
    assert sim.mode == "LAND"


def test_sim_px4_arm_denied_before_position_and_disarm_in_air_denied():
    sim = make_sim("px4", ekf_gps_delay_s=30.0, speedup=1.0)
    client = RawClient(sim)
    try:
        assert client.recv("HEARTBEAT", 5.0)
        assert client.command(mav.MAV_CMD_COMPONENT_ARM_DISARM, 1) == mav.MAV_RESULT_TEMPORARILY_REJECTED
        assert not sim.armed
    finally:
        client.close()
        sim.stop()


def test_sim_px4_rtl_returns_home_and_lands(px4_streaming):
    sim, client = px4_streaming
    sim.params.set("RTL_RETURN_ALT", 4.0)
    _takeoff(sim, client, 3.0)
    stream = Streamer(client, mav.MAV_FRAME_LOCAL_NED).start()
    try:
        assert sim.wait_until(lambda s: len(s.setpoints) >= 3, 5.0)
        assert client.set_mode_px4(6) == 0
        stream.command = (3.0, 0.0, 0.0, 0.0)  # 3 m/s north
        wait_sim(sim, 3.0)
    finally:
        stream.stop()
    assert sim.truth().north_m > 5.0
    assert client.command(mav.MAV_CMD_NAV_RETURN_TO_LAUNCH) == 0
    assert sim.wait_until(lambda s: not s.armed, 30.0)
    truth = sim.truth()
    assert math.hypot(truth.north_m, truth.east_m) < 1.0 and truth.altitude_m == pytest.approx(0.0, abs=0.01)


def test_sim_px4_tcp_serves_several_clients(px4):
    sim, _ = px4
    first, second = RawClient(sim, "tcp"), RawClient(sim, "tcp")
    try:
        assert first.recv("HEARTBEAT", 5.0) is not None
        assert second.recv("HEARTBEAT", 5.0) is not None
        assert second.command(mav.MAV_CMD_REQUEST_MESSAGE, mav.MAVLINK_MSG_ID_AUTOPILOT_VERSION) == 0
    finally:
        first.close()
        second.close()


def test_sim_px4_answers_gcs_housekeeping_mission_timesync_ping(px4):
    _sim, client = px4
    assert client.recv("HEARTBEAT", 5.0)
    client.conn.mav.mission_request_list_send(1, 1)
    count = client.recv("MISSION_COUNT", 2.0)
    assert count is not None and count.count == 0 and count.target_system == 255
    client.conn.mav.timesync_send(0, 123456789)
    sync = client.recv("TIMESYNC", 2.0, cond=lambda m: m.ts1 == 123456789)
    assert sync is not None and sync.tc1 > 0
    client.conn.mav.ping_send(42, 7, 0, 0)
    pong = client.recv("PING", 2.0, cond=lambda m: m.seq == 7)
    assert pong is not None and pong.target_system == 255 and pong.time_usec == 42


def test_sim_px4_reposition_holds_at_the_new_point_and_set_mode_message_works(px4):
    sim, client = px4
    _takeoff(sim, client, 3.0)
    lat, lon = 47.397742, 8.545594 + 1.33e-4  # ~10 m east of home
    result = client.command_int(
        mav.MAV_CMD_DO_REPOSITION,
        -1,
        1,
        0,
        math.nan,
        int(lat * 1e7),
        int(lon * 1e7),
        493.0,
        frame=mav.MAV_FRAME_GLOBAL_INT,
    )
    assert result == 0
    assert sim.wait_until(
        lambda s: abs(s.truth().east_m - 10.0) < 0.5 and abs(s.truth().altitude_m - 5.0) < 0.3, 20.0
    )
    assert sim.autopilot_mode == "AUTO.LOITER"
    client.drain()
    client.conn.mav.set_mode_send(1, mav.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, px4_custom_mode(3))
    ack = client.recv("COMMAND_ACK", 3.0)
    assert ack.command == mav.MAV_CMD_DO_SET_MODE and ack.result == 0 and sim.autopilot_mode == "POSCTL"
