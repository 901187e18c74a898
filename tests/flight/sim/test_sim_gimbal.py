"""The simulated autopilot's gimbal (protocol v2) in both personalities, through raw pymavlink: discovery,
primary control, pitch setpoints (command and message), the attitude stream; absent without the mount parameters.
Then the flight link end to end through both backends: pymavlink, and MAVSDK's Gimbal plugin (PX4's default)."""

from __future__ import annotations

import logging
import math
import time

import pytest
from pymavlink.dialects.v20 import common as mav

from flight.control.gimbal import (
    FLAG_PITCH_LOCK,
    FLAG_YAW_IN_VEHICLE_FRAME,
    GIMBAL_LOST_S,
    GimbalCmd,
    pitch_yaw_from_quaternion,
    quaternion_from_pitch_yaw,
)
from flight.control.types import ZERO_CMD
from flight.link.connection import connect
from flight.sim.gimbal import NEUTRAL_PITCH_DEG
from tests.flight.sim.test_sim_support import RawClient, make_sim, wait_sim

MOUNT = {"px4": {"MNT_MODE_IN": 4, "MNT_MODE_OUT": 2}, "ardupilot": {"MNT1_TYPE": 1}}
DEVICE = {"px4": mav.MAV_COMP_ID_GIMBAL, "ardupilot": 1}
TRANSPORT = {"px4": "udp", "ardupilot": "tcp"}
BACKEND_AUTOPILOT = [("pymavlink", "px4"), ("pymavlink", "ardupilot"), ("mavsdk", "px4"), ("mavsdk", "ardupilot")]


def _connect(sim, backend: str, autopilot: str):
    return connect(sim.url(backend, TRANSPORT[autopilot]), autopilot=autopilot, backend=backend,
                   connect_timeout_s=10.0)


@pytest.fixture(params=["px4", "ardupilot"])
def gimbal_sim(request):
    sim = make_sim(request.param, params=MOUNT[request.param])
    client = RawClient(sim)
    yield request.param, sim, client
    client.close()
    sim.stop()


def _attitude(client, timeout_s: float = 5.0):
    return client.fresh("GIMBAL_DEVICE_ATTITUDE_STATUS", timeout_s)


def test_discovery_answers_manager_information_from_the_autopilot(gimbal_sim) -> None:
    name, sim, client = gimbal_sim
    wait_sim(sim, 0.5)
    client.drain()
    result = client.command(mav.MAV_CMD_REQUEST_MESSAGE, mav.MAVLINK_MSG_ID_GIMBAL_MANAGER_INFORMATION)
    assert result == mav.MAV_RESULT_ACCEPTED
    info = client.recv("GIMBAL_MANAGER_INFORMATION", 5.0)
    assert info is not None
    assert info.get_srcComponent() == mav.MAV_COMP_ID_AUTOPILOT1  # both run the manager in the autopilot
    assert info.gimbal_device_id == DEVICE[name]
    assert math.degrees(info.pitch_min) == pytest.approx(-90.0)
    assert info.cap_flags & mav.GIMBAL_MANAGER_CAP_FLAGS_HAS_PITCH_AXIS


def test_device_information_from_the_device(gimbal_sim) -> None:
    """GIMBAL_DEVICE_INFORMATION on request (MAVSDK lists a gimbal only after it): PX4's device (154) answers
    itself, with gimbal_device_id 0 as in its attitude (it is its own component); ArduPilot's autopilot for device 1."""
    name, sim, client = gimbal_sim
    wait_sim(sim, 0.5)
    client.drain()
    client.conn.mav.command_long_send(1, DEVICE[name], mav.MAV_CMD_REQUEST_MESSAGE, 0,
                                      mav.MAVLINK_MSG_ID_GIMBAL_DEVICE_INFORMATION, 0, 0, 0, 0, 0, 0)
    info = client.recv("GIMBAL_DEVICE_INFORMATION", 5.0)
    assert info is not None and info.get_srcComponent() == DEVICE[name]
    assert info.gimbal_device_id == (0 if name == "px4" else 1)
    assert math.degrees(info.pitch_min) == pytest.approx(sim.gimbal.pitch_range_deg()[0])
    assert _attitude(client).gimbal_device_id == (0 if name == "px4" else 1)


def test_set_attitude_message_moves_the_gimbal(gimbal_sim) -> None:
    """GIMBAL_MANAGER_SET_ATTITUDE, the form MAVSDK streams: pitch and yaw from the quaternion."""
    _name, sim, client = gimbal_sim
    wait_sim(sim, 0.5)
    q = quaternion_from_pitch_yaw(-40.0, 0.0)
    client.conn.mav.gimbal_manager_set_attitude_send(1, 1, FLAG_PITCH_LOCK, 0, q, math.nan, math.nan, math.nan)
    wait_sim(sim, 1.5)
    assert pitch_yaw_from_quaternion(_attitude(client).q)[0] == pytest.approx(-40.0, abs=1.0)
    assert sim.gimbal.setpoints[-1].yaw_deg == pytest.approx(0.0, abs=1e-9)


def test_attitude_stream_and_manager_status(gimbal_sim) -> None:
    name, sim, client = gimbal_sim
    wait_sim(sim, 0.5)
    msgs = client.collect(1.0, ["GIMBAL_DEVICE_ATTITUDE_STATUS", "GIMBAL_MANAGER_STATUS", "HEARTBEAT"])
    att = [m for m in msgs if m.get_type() == "GIMBAL_DEVICE_ATTITUDE_STATUS"]
    status = [m for m in msgs if m.get_type() == "GIMBAL_MANAGER_STATUS"]
    assert len(att) >= 5 and len(status) >= 2  # 10 Hz and 5 Hz of simulated time (10x)
    assert {m.get_srcComponent() for m in att} == {DEVICE[name] if name == "px4" else 1}
    assert att[-1].flags & FLAG_PITCH_LOCK and att[-1].flags & FLAG_YAW_IN_VEHICLE_FRAME
    assert pitch_yaw_from_quaternion(att[-1].q)[0] == pytest.approx(NEUTRAL_PITCH_DEG, abs=0.5)
    gimbal_beats = [m for m in msgs if m.get_type() == "HEARTBEAT" and m.type == mav.MAV_TYPE_GIMBAL]
    assert bool(gimbal_beats) == (name == "px4")  # PX4's device is a MAVLink component of its own


def test_configure_takes_control_and_set_pitchyaw_moves_the_gimbal(gimbal_sim) -> None:
    _name, sim, client = gimbal_sim
    wait_sim(sim, 0.5)
    assert client.command(mav.MAV_CMD_DO_GIMBAL_MANAGER_CONFIGURE, 255, 190, -1, -1, 0, 0, 0) == \
        mav.MAV_RESULT_ACCEPTED
    status = client.fresh("GIMBAL_MANAGER_STATUS", 3.0)
    assert (status.primary_control_sysid, status.primary_control_compid) == (255, 190)
    client.conn.mav.gimbal_manager_set_pitchyaw_send(1, 1, FLAG_YAW_IN_VEHICLE_FRAME, 0, math.radians(-50.0), 0.0,
                                                     math.nan, math.nan)
    wait_sim(sim, 1.5)
    pitch, yaw = pitch_yaw_from_quaternion(_attitude(client).q)
    assert pitch == pytest.approx(-50.0, abs=1.0)
    assert yaw == pytest.approx(0.0, abs=0.5)
    # the command form, and a pitch beyond the device's range is held at its limit
    assert client.command(mav.MAV_CMD_DO_GIMBAL_MANAGER_PITCHYAW, -120.0, 0.0, math.nan, math.nan, 0, 0, 0) == \
        mav.MAV_RESULT_ACCEPTED
    wait_sim(sim, 2.0)
    assert pitch_yaw_from_quaternion(_attitude(client).q)[0] == pytest.approx(-90.0, abs=1.0)
    # release (-3): nobody in control; the gimbal keeps its angle
    assert client.command(mav.MAV_CMD_DO_GIMBAL_MANAGER_CONFIGURE, -3, -3, -1, -1, 0, 0, 0) == mav.MAV_RESULT_ACCEPTED
    status = client.fresh("GIMBAL_MANAGER_STATUS", 3.0)
    assert status.primary_control_sysid == 0
    assert pitch_yaw_from_quaternion(_attitude(client).q)[0] == pytest.approx(-90.0, abs=1.0)


def test_slew_rate_and_first_order_response(gimbal_sim) -> None:
    _name, sim, _client = gimbal_sim
    wait_sim(sim, 0.3)
    with sim._lock:
        sim.gimbal.target_pitch_deg = 20.0
        start, t0 = sim.gimbal.pitch_deg, sim.sim_time_s
    wait_sim(sim, 0.2)
    with sim._lock:
        moved, elapsed_s = sim.gimbal.pitch_deg - start, sim.sim_time_s - t0
    # never faster than the slew limit over the simulated time that passed (a loaded machine lets more pass)
    assert 0.0 < moved <= 120.0 * (elapsed_s + 0.05) + 1.0, (moved, elapsed_s)


def test_a_setpoint_from_another_component_is_ignored_once_control_is_taken(gimbal_sim) -> None:
    _name, sim, client = gimbal_sim
    wait_sim(sim, 0.5)
    assert client.command(mav.MAV_CMD_DO_GIMBAL_MANAGER_CONFIGURE, 42, 1, -1, -1, 0, 0, 0) == mav.MAV_RESULT_ACCEPTED
    client.conn.mav.gimbal_manager_set_pitchyaw_send(1, 1, 0, 0, math.radians(-60.0), 0.0, math.nan, math.nan)
    assert client.command(mav.MAV_CMD_DO_GIMBAL_MANAGER_PITCHYAW, -60.0, 0.0, math.nan, math.nan, 0, 0, 0) == \
        mav.MAV_RESULT_DENIED
    wait_sim(sim, 1.0)
    assert sim.gimbal.ignored == 2
    assert pitch_yaw_from_quaternion(_attitude(client).q)[0] == pytest.approx(NEUTRAL_PITCH_DEG, abs=0.5)


@pytest.mark.parametrize("autopilot", ["px4", "ardupilot"])
def test_no_gimbal_without_the_mount_parameters(autopilot: str) -> None:
    sim = make_sim(autopilot)
    client = RawClient(sim)
    try:
        wait_sim(sim, 0.5)
        result = client.command(mav.MAV_CMD_REQUEST_MESSAGE, mav.MAVLINK_MSG_ID_GIMBAL_MANAGER_INFORMATION)
        assert result in (mav.MAV_RESULT_UNSUPPORTED, mav.MAV_RESULT_FAILED)
        assert client.recv("GIMBAL_DEVICE_ATTITUDE_STATUS", 0.5) is None
    finally:
        client.close()
        sim.stop()


def _wait(predicate, timeout_s: float) -> bool:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if predicate():
            return True
        time.sleep(0.02)
    return predicate()


@pytest.mark.timeout(120)
@pytest.mark.parametrize(("backend", "autopilot"), BACKEND_AUTOPILOT)
def test_flight_link_discovers_controls_and_releases_the_gimbal(backend: str, autopilot: str, caplog) -> None:
    """The link end to end: discovery at connect, the attitude in the vehicle state, control taken on the first
    setpoint while following, pitch setpoints flown (yaw 0 in the vehicle frame), control released by the safe
    stop, and a gimbal that goes silent leaves the state (the fixed mount applies), logged."""
    sim = make_sim(autopilot, params=MOUNT[autopilot])
    link = _connect(sim, backend, autopilot)
    try:
        assert _wait(lambda: link.gimbal is not None, 10.0)
        assert link.gimbal.device_id == DEVICE[autopilot] and link.gimbal.manager_compid == 1
        assert (link.gimbal.pitch_min_deg, link.gimbal.pitch_max_deg) == \
            pytest.approx(sim.gimbal.pitch_range_deg(), abs=1e-3)
        assert _wait(lambda: math.isfinite(link.state().gimbal_pitch_deg), 5.0)
        assert link.state().gimbal_pitch_deg == pytest.approx(NEUTRAL_PITCH_DEG, abs=0.5)
        assert link.state().gimbal_yaw_deg == pytest.approx(0.0, abs=0.5)
        assert not link.send_gimbal(GimbalCmd(-50.0))  # not following: nothing is commanded
        link.wait_ready(30.0)
        link.arm_and_takeoff(3.0, timeout_s=30.0)
        link.start_follow()
        assert link.send_gimbal(GimbalCmd(-50.0))
        assert sim.gimbal.primary == (link.config.sysid, link.config.compid)

        def flown() -> bool:
            link.send(ZERO_CMD)
            link.send_gimbal(GimbalCmd(-50.0))
            return abs(link.state().gimbal_pitch_deg + 50.0) < 0.5

        assert _wait(flown, 5.0)
        assert link.stats()["gimbal_setpoints_sent"] > 0
        assert sim.gimbal.setpoints[-1].source == (link.config.sysid, link.config.compid)
        assert sim.gimbal.setpoints[-1].yaw_deg == pytest.approx(0.0, abs=1e-6)
        link.stop_follow()
        assert sim.gimbal.primary == (0, 0)  # released: the gimbal keeps its angle
        sent = len(sim.gimbal.setpoints)
        wait_sim(sim, 0.5)
        assert len(sim.gimbal.setpoints) == sent
        assert link.state().gimbal_pitch_deg == pytest.approx(-50.0, abs=0.5)
        # the gimbal goes silent (its driver disabled): after GIMBAL_LOST_S its attitude leaves the state
        with caplog.at_level(logging.WARNING, logger="flight.link.sender"):
            sim.params.set("MNT_MODE_IN" if autopilot == "px4" else "MNT1_TYPE", -1 if autopilot == "px4" else 0)
            assert _wait(lambda: not math.isfinite(link.state().gimbal_pitch_deg), GIMBAL_LOST_S + 3.0)
        assert any("gimbal lost" in r.getMessage() for r in caplog.records)
    finally:
        link.close()
        sim.stop()


@pytest.mark.parametrize("backend", ["pymavlink", "mavsdk"])
def test_flight_link_without_a_gimbal_reports_none(backend: str) -> None:
    sim = make_sim("px4")
    link = _connect(sim, backend, "px4")
    try:
        wait_sim(sim, 2.0)
        assert link.gimbal is None and not math.isfinite(link.state().gimbal_pitch_deg)
        assert not link.send_gimbal(GimbalCmd(-50.0))
    finally:
        link.close()
        sim.stop()
