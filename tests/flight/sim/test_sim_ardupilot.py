"""The ArduCopter personality of the simulated autopilot, through raw pymavlink on ephemeral loopback ports."""

from __future__ import annotations

import itertools
import math
import statistics

import pytest

from tests.flight.sim.test_sim_support import RawClient, Streamer, make_sim, mav, wait_sim

GUIDED, LOITER, RTL, LAND, BRAKE = 4, 5, 6, 9, 17


@pytest.fixture
def ap():
    sim = make_sim("ardupilot")
    client = RawClient(sim, "tcp")
    yield sim, client
    client.close()
    sim.stop()


def _guided_takeoff(sim, client, alt_m: float = 3.0) -> None:
    assert sim.wait_until(lambda s: s.position_valid, 10.0)
    assert client.set_mode_ap(GUIDED) == 0
    assert client.command(mav.MAV_CMD_COMPONENT_ARM_DISARM, 1) == 0
    assert client.command(mav.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, alt_m) == 0
    assert sim.wait_until(lambda s: s.truth().altitude_m > alt_m - 0.3, 20.0)
    assert sim.autopilot_mode == "GUIDED"


def test_sim_ardupilot_streams_nothing_but_heartbeat_until_asked(ap):
    sim, client = ap
    hb = client.recv("HEARTBEAT", 5.0)
    assert hb.autopilot == mav.MAV_AUTOPILOT_ARDUPILOTMEGA and hb.type == mav.MAV_TYPE_QUADROTOR
    assert hb.custom_mode == 0  # STABILIZE
    assert sim.wait_until(lambda s: s.position_valid, 10.0)
    seen = client.count(0.6)
    assert seen["HEARTBEAT"] > 0
    assert not set(seen) - {"HEARTBEAT", "STATUSTEXT", "HOME_POSITION"}, seen


def test_sim_ardupilot_set_message_interval_rate_in_sim_time(ap):
    _sim, client = ap
    assert client.recv("HEARTBEAT", 5.0)
    assert client.command(mav.MAV_CMD_SET_MESSAGE_INTERVAL, mav.MAVLINK_MSG_ID_ATTITUDE, 100_000) == 0
    times = [m.time_boot_ms for m in client.collect(0.6, "ATTITUDE")]
    gaps = [b - a for a, b in itertools.pairwise(times)]
    assert len(gaps) >= 10 and statistics.median(gaps) == pytest.approx(100, abs=3)
    assert client.command(mav.MAV_CMD_SET_MESSAGE_INTERVAL, mav.MAVLINK_MSG_ID_ATTITUDE, -1) == 0
    client.collect(0.2)
    assert client.collect(0.4, "ATTITUDE") == []


def test_sim_ardupilot_request_data_stream_and_sr_params(ap):
    sim, client = ap
    assert sim.wait_until(lambda s: s.position_valid, 10.0)
    client.conn.mav.request_data_stream_send(1, 1, mav.MAV_DATA_STREAM_POSITION, 5, 1)
    assert client.recv("GLOBAL_POSITION_INT", 2.0) is not None
    assert client.recv("LOCAL_POSITION_NED", 2.0) is not None
    client.conn.mav.param_set_send(1, 1, b"SR0_EXTRA3", 2.0, mav.MAV_PARAM_TYPE_INT16)
    echo = client.recv("PARAM_VALUE", 2.0, cond=lambda m: m.param_id == "SR0_EXTRA3")
    assert echo.param_value == 2.0  # ArduPilot casts integers to float
    assert client.recv("EKF_STATUS_REPORT", 3.0) is not None
    assert client.recv("BATTERY_STATUS", 3.0) is not None


def test_sim_ardupilot_guided_arm_refused_until_ekf_uses_gps():
    sim = make_sim("ardupilot", ekf_gps_delay_s=4.0, speedup=2.0)
    client = RawClient(sim)
    try:
        assert client.recv("HEARTBEAT", 5.0)
        assert client.set_mode_ap(GUIDED) == 0  # disarmed: any mode, the arming checks decide
        assert client.command(mav.MAV_CMD_COMPONENT_ARM_DISARM, 1) == mav.MAV_RESULT_FAILED
        assert not sim.armed and sim.sim_time_s < 4.0
        text = client.recv("STATUSTEXT", 10.0, cond=lambda m: "is using GPS" in m.text)
        assert text is not None and text.text == "EKF3 IMU0 is using GPS"
        assert client.command(mav.MAV_CMD_COMPONENT_ARM_DISARM, 1) == 0
        assert sim.armed
    finally:
        client.close()
        sim.stop()


def test_sim_ardupilot_guided_velocity_times_out_after_3_s(ap):
    sim, client = ap
    _guided_takeoff(sim, client)
    speeds = []
    sim.add_step_listener(lambda t: speeds.append((t.time_s, math.hypot(t.vn_m_s, t.ve_m_s))))
    client.velocity(mav.MAV_FRAME_BODY_OFFSET_NED, 2.0)  # one target, never repeated
    assert sim.wait_until(lambda s: len(s.setpoints) == 1, 5.0)
    t0 = sim.setpoints[0].sim_time_s
    wait_sim(sim, 5.5)
    at = {round(t - t0, 2): v for t, v in speeds}
    moving = [v for dt, v in at.items() if 1.5 <= dt <= 2.9]
    stopped = [v for dt, v in at.items() if 4.8 <= dt <= 5.4]
    assert min(moving) > 1.5, "the target must hold for GUID_TIMEOUT"
    assert max(stopped) < 0.3, "after 3 s without a new target GUIDED stops the vehicle"
    assert sim.mode == "GUIDED"


@pytest.fixture
def ap_3x():
    """At 3x, not 10x: the streamer sends on the wall clock, and at 10x a 150 ms stall of a loaded machine is 1.5 s
    of simulated flight without the new command (a clean-clone CI run flew 3.95 of the > 4 m asked)."""
    sim = make_sim("ardupilot", speedup=3.0)
    client = RawClient(sim, "tcp")
    yield sim, client
    client.close()
    sim.stop()


def test_sim_ardupilot_body_offset_forward_moves_along_heading_and_yaw_rate_is_clockwise(ap_3x):
    sim, client = ap_3x
    _guided_takeoff(sim, client)
    stream = Streamer(client, mav.MAV_FRAME_BODY_OFFSET_NED).start()
    try:
        yaw0 = sim.truth().yaw_deg
        stream.command = (0.0, 0.0, 0.0, 30.0)
        wait_sim(sim, 3.0)
        stream.command = (0.0, 0.0, 0.0, 0.0)
        wait_sim(sim, 1.0)
        assert 70.0 <= (sim.truth().yaw_deg - yaw0) % 360.0 <= 110.0
        start = sim.truth()
        stream.command = (2.0, 0.0, 0.0, 0.0)
        wait_sim(sim, 3.0)
        end = sim.truth()
    finally:
        stream.stop()
    heading = math.radians(start.yaw_deg)
    dn, de = end.north_m - start.north_m, end.east_m - start.east_m
    assert dn * math.cos(heading) + de * math.sin(heading) > 4.0
    assert abs(-dn * math.sin(heading) + de * math.cos(heading)) < 0.5


def test_sim_ardupilot_guided_before_takeoff_cancels_it_and_disarms(ap):
    sim, client = ap
    assert sim.wait_until(lambda s: s.position_valid, 10.0)
    stream = Streamer(client, mav.MAV_FRAME_BODY_OFFSET_NED).start()  # "offboard" started on the ground
    try:
        assert client.set_mode_ap(GUIDED) == 0
        assert client.command(mav.MAV_CMD_COMPONENT_ARM_DISARM, 1) == 0
        armed_s = sim.sim_time_s
        assert client.command(mav.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, 5.0) == 0
        heights = []
        sim.add_step_listener(lambda t: heights.append(t.altitude_m))
        assert sim.wait_until(lambda s: not s.armed, 20.0)
        disarmed_s = sim.sim_time_s
    finally:
        stream.stop()
    assert max(heights) < 0.3, "the stream of targets cancels the take-off"
    assert 9.0 <= disarmed_s - armed_s <= 12.0  # DISARM_DELAY 10 s on the ground


def test_sim_ardupilot_land_descends_and_disarms(ap):
    sim, client = ap
    _guided_takeoff(sim, client, 2.0)
    assert client.command(mav.MAV_CMD_NAV_LAND) == 0
    assert client.fresh("HEARTBEAT", 2.0).custom_mode == LAND
    assert sim.wait_until(lambda s: not s.armed, 20.0)
    assert sim.truth().altitude_m == pytest.approx(0.0, abs=0.01)


def test_sim_ardupilot_brake_and_loiter_stop_and_hold(ap):
    sim, client = ap
    _guided_takeoff(sim, client)
    stream = Streamer(client, mav.MAV_FRAME_LOCAL_NED).start()
    try:
        stream.command = (0.0, 3.0, 0.0, 0.0)  # 3 m/s east
        wait_sim(sim, 2.0)
    finally:
        stream.stop()
    assert client.set_mode_ap(BRAKE) == 0
    wait_sim(sim, 2.0)
    stopped = sim.truth()
    wait_sim(sim, 3.0)
    later = sim.truth()
    assert math.hypot(later.vn_m_s, later.ve_m_s) < 0.1
    assert math.hypot(later.north_m - stopped.north_m, later.east_m - stopped.east_m) < 0.5
    assert later.altitude_m == pytest.approx(3.0, abs=0.4)
    assert client.set_mode_ap(LOITER) == 0 and sim.mode == "LOITER"


def test_sim_ardupilot_rtl_flies_home_and_lands(ap):
    sim, client = ap
    sim.params.set("RTL_ALT", 500)
    _guided_takeoff(sim, client)
    client.position(mav.MAV_FRAME_LOCAL_NED, 8.0, -6.0, -3.0)  # position targets do not time out
    assert sim.wait_until(lambda s: math.hypot(s.truth().north_m - 8, s.truth().east_m + 6) < 0.5, 20.0)
    assert client.command(mav.MAV_CMD_NAV_RETURN_TO_LAUNCH) == 0
    assert sim.wait_until(lambda s: not s.armed, 40.0)
    end = sim.truth()
    assert math.hypot(end.north_m, end.east_m) < 1.0


def test_sim_ardupilot_arming_refused_in_land_mode(ap):
    sim, client = ap
    assert sim.wait_until(lambda s: s.position_valid, 10.0)
    assert client.set_mode_ap(LAND) == 0
    assert client.command(mav.MAV_CMD_COMPONENT_ARM_DISARM, 1) == mav.MAV_RESULT_FAILED
    assert client.set_mode_ap(99) == mav.MAV_RESULT_FAILED  # no such mode


def test_sim_ardupilot_set_mode_message_is_acked_with_its_message_id(ap):
    sim, client = ap
    assert client.recv("HEARTBEAT", 5.0)
    client.drain()
    client.conn.mav.set_mode_send(1, mav.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, LOITER)
    ack = client.recv("COMMAND_ACK", 3.0)
    assert ack is not None and ack.command == mav.MAVLINK_MSG_ID_SET_MODE and ack.result == 0
    assert sim.autopilot_mode == "LOITER"
    hb = client.recv("HEARTBEAT", 1.0, cond=lambda m: m.custom_mode == LOITER)
    assert hb is not None


def test_sim_ardupilot_reposition_flies_to_a_global_point_in_guided(ap):
    sim, client = ap
    _guided_takeoff(sim, client)
    lat, lon = 47.397742 + 9e-5, 8.545594  # ~10 m north of home
    assert (
        client.command_int(
            mav.MAV_CMD_DO_REPOSITION,
            -1,
            0,
            0,
            math.nan,
            int(lat * 1e7),
            int(lon * 1e7),
            4.0,
            frame=mav.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
        )
        == 0
    )
    assert sim.wait_until(
        lambda s: abs(s.truth().north_m - 10.0) < 0.5 and abs(s.truth().altitude_m - 4.0) < 0.3, 20.0
    )
    assert client.command(mav.MAV_CMD_DO_CHANGE_SPEED, 0, 3.0, -1) == 0
    assert sim.params.get("WPNAV_SPEED") == 300.0
