"""The gimbal through the MAVSDK backend (mavsdk 4.x Gimbal plugin) against the simulated gimbal manager and
device over MAVLink on loopback ports: discovery, the attitude in the vehicle state, primary control, pitch
setpoints (GIMBAL_MANAGER_SET_ATTITUDE, streamed), release on the safe stop, and a gimbal that goes silent."""

from __future__ import annotations

import logging
import math
import time

import pytest
from pymavlink.dialects.v20 import common as mav

from flight.connect import connect
from flight.gimbal import GIMBAL_LOST_S, GimbalCmd
from flight.sim.gimbal import NEUTRAL_PITCH_DEG
from flight.types import ZERO_CMD
from tests.flight.test_sim_support import RawClient, make_sim, wait_sim

pytest.importorskip("mavsdk")

MOUNT = {"px4": {"MNT_MODE_IN": 4, "MNT_MODE_OUT": 2}, "ardupilot": {"MNT1_TYPE": 1}}
DEVICE = {"px4": mav.MAV_COMP_ID_GIMBAL, "ardupilot": 1}
TRANSPORT = {"px4": "udp", "ardupilot": "tcp"}


def _wait(predicate, timeout_s: float) -> bool:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if predicate():
            return True
        time.sleep(0.02)
    return predicate()


@pytest.mark.parametrize("autopilot", ["px4", "ardupilot"])
def test_sim_device_information_as_mavsdk_asks_for_it(autopilot: str) -> None:
    """MAVSDK lists a gimbal only after GIMBAL_DEVICE_INFORMATION: PX4's device (154) answers it itself, with
    gimbal_device_id 0 (it is its own component); ArduPilot's autopilot answers it for device 1."""
    sim = make_sim(autopilot, params=MOUNT[autopilot])
    client = RawClient(sim)
    try:
        wait_sim(sim, 0.5)
        client.drain()
        client.conn.mav.command_long_send(1, DEVICE[autopilot], mav.MAV_CMD_REQUEST_MESSAGE, 0,
                                          mav.MAVLINK_MSG_ID_GIMBAL_DEVICE_INFORMATION, 0, 0, 0, 0, 0, 0)
        info = client.recv("GIMBAL_DEVICE_INFORMATION", 5.0)
        assert info is not None and info.get_srcComponent() == DEVICE[autopilot]
        assert info.gimbal_device_id == (0 if autopilot == "px4" else 1)
        assert math.degrees(info.pitch_min) == pytest.approx(sim.gimbal.pitch_range_deg()[0])
        att = client.recv("GIMBAL_DEVICE_ATTITUDE_STATUS", 5.0)
        assert att.gimbal_device_id == (0 if autopilot == "px4" else 1)
    finally:
        client.close()
        sim.stop()


@pytest.mark.timeout(120)
@pytest.mark.parametrize("autopilot", ["px4", "ardupilot"])
def test_mavsdk_link_discovers_controls_and_releases_the_gimbal(autopilot: str, caplog) -> None:
    sim = make_sim(autopilot, params=MOUNT[autopilot])
    link = connect(sim.url("mavsdk", TRANSPORT[autopilot]), autopilot=autopilot, backend="mavsdk",
                   connect_timeout_s=10.0)
    try:
        assert _wait(lambda: link.gimbal is not None, 10.0)
        assert link.gimbal.device_id == DEVICE[autopilot] and link.gimbal.manager_compid == 1
        assert (link.gimbal.pitch_min_deg, link.gimbal.pitch_max_deg) == \
            pytest.approx(sim.gimbal.pitch_range_deg(), abs=1e-3)
        assert _wait(lambda: math.isfinite(link.state().gimbal_pitch_deg), 5.0)
        assert link.state().gimbal_pitch_deg == pytest.approx(NEUTRAL_PITCH_DEG, abs=0.5)
        assert link.state().gimbal_yaw_deg == pytest.approx(0.0, abs=0.5)
        assert not link.send_gimbal(GimbalCmd(-50.0))  # not following: nothing is commanded
        link.wait_ready(20.0)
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
        assert sim.gimbal.setpoints and sim.gimbal.setpoints[-1].source == (link.config.sysid, link.config.compid)
        assert sim.gimbal.setpoints[-1].yaw_deg == pytest.approx(0.0, abs=1e-6)
        link.stop_follow()
        assert sim.gimbal.primary == (0, 0)  # released: the gimbal keeps its angle
        sent = len(sim.gimbal.setpoints)
        wait_sim(sim, 0.5)
        assert len(sim.gimbal.setpoints) == sent
        assert link.state().gimbal_pitch_deg == pytest.approx(-50.0, abs=0.5)
        # the gimbal goes silent (its driver disabled): after GIMBAL_LOST_S its attitude leaves the state
        with caplog.at_level(logging.WARNING, logger="flight.link"):
            sim.params.set("MNT_MODE_IN" if autopilot == "px4" else "MNT1_TYPE", -1 if autopilot == "px4" else 0)
            assert _wait(lambda: not math.isfinite(link.state().gimbal_pitch_deg), GIMBAL_LOST_S + 3.0)
        assert any("gimbal lost" in r.getMessage() for r in caplog.records)
    finally:
        link.close()
        sim.stop()


def test_mavsdk_link_without_a_gimbal_reports_none() -> None:
    sim = make_sim("px4")
    link = connect(sim.url("mavsdk", "udp"), autopilot="px4", backend="mavsdk", connect_timeout_s=10.0)
    try:
        wait_sim(sim, 2.0)
        assert link.gimbal is None and not math.isfinite(link.state().gimbal_pitch_deg)
        assert not link.send_gimbal(GimbalCmd(-50.0))
    finally:
        link.close()
        sim.stop()
