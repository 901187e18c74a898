"""Unit tests of the pymavlink backend without sockets: command/ACK handling, setpoint encoding, HEARTBEAT parsing."""
from __future__ import annotations

import math

import pytest
from pymavlink.dialects.v20 import ardupilotmega as mav

from flight.control.types import CommandRejected, FlightMode, LinkTimeout, VelocityBodyCmd
from flight.link.config import LinkConfig
from flight.link.endpoint import parse_url
from flight.link.mavlink_link import VELOCITY_YAWRATE_TYPE_MASK, PymavlinkBackend


class FakeMav:
    """Stands in for pymavlink's MAVLink encoder; `answer(command, attempt)` gives the ACK results to feed back."""

    def __init__(self, backend: PymavlinkBackend, answer) -> None:
        self.backend, self.answer = backend, answer
        self.commands: list[tuple] = []
        self.setpoints: list[tuple] = []

    def command_long_send(self, target_system, target_component, command, confirmation, *params):
        self.commands.append((command, confirmation, params))
        for result in self.answer(command, confirmation):
            self.backend._on_ack(command, result)

    def set_position_target_local_ned_send(self, *fields):
        self.setpoints.append(fields)

    def heartbeat_send(self, *fields):
        pass


class FakeConn:
    def __init__(self, mav_) -> None:
        self.mav = mav_


def make_backend(autopilot: str, answer) -> tuple[PymavlinkBackend, FakeMav]:
    cfg = LinkConfig(command_ack_timeout_s=0.05, command_retries=1)
    backend = PymavlinkBackend(parse_url("udpout:127.0.0.1:14550"), autopilot, cfg)
    fake = FakeMav(backend, answer)
    backend._conn = FakeConn(fake)
    backend._target_system, backend._target_component = 1, 1
    return backend, fake


def test_accepted_command_returns_and_denied_raises_with_the_result():
    backend, fake = make_backend("ardupilot", lambda c, a: [mav.MAV_RESULT_ACCEPTED])
    backend.set_mode(FlightMode.GUIDED)
    command, _confirmation, params = fake.commands[-1]
    assert command == mav.MAV_CMD_DO_SET_MODE and params[:2] == (1.0, 4.0)
    backend, fake = make_backend("ardupilot", lambda c, a: [mav.MAV_RESULT_DENIED])
    with pytest.raises(CommandRejected) as info:
        backend.arm()  # ArduPilot: GUIDED first, refused here
    assert info.value.result == "MAV_RESULT_DENIED"


def test_unanswered_command_is_retried_then_times_out_naming_it():
    backend, fake = make_backend("px4", lambda c, a: [])
    with pytest.raises(LinkTimeout, match="MAV_CMD_COMPONENT_ARM_DISARM"):
        backend.arm()
    assert [c[1] for c in fake.commands] == [0, 1]  # confirmation counts the re-sends


def test_in_progress_keeps_waiting_for_the_final_answer():
    answers = {0: [mav.MAV_RESULT_IN_PROGRESS]}
    backend, fake = make_backend("px4", lambda c, a: answers.get(a, [mav.MAV_RESULT_ACCEPTED]))
    backend.arm()  # first try only says IN_PROGRESS; the retry is accepted
    assert len(fake.commands) == 2


def test_px4_mode_numbers_on_the_wire():
    backend, fake = make_backend("px4", lambda c, a: [mav.MAV_RESULT_ACCEPTED])
    backend.set_mode(FlightMode.OFFBOARD)
    backend.set_mode(FlightMode.HOLD)
    assert [c[2][:3] for c in fake.commands] == [(1.0, 6.0, 0.0), (1.0, 4.0, 3.0)]


@pytest.mark.parametrize(("autopilot", "frame"), [("ardupilot", mav.MAV_FRAME_BODY_OFFSET_NED),
                                                  ("px4", mav.MAV_FRAME_BODY_NED)])
def test_setpoint_is_body_velocity_plus_yaw_rate_in_rad_s(autopilot, frame):
    backend, fake = make_backend(autopilot, lambda c, a: [])
    backend.send_setpoint(VelocityBodyCmd(forward_m_s=2.0, right_m_s=-1.0, down_m_s=0.5, yawspeed_deg_s=90.0))
    (fields,) = fake.setpoints
    assert fields[3] == frame and fields[4] == VELOCITY_YAWRATE_TYPE_MASK == 1479
    assert fields[8:11] == (2.0, -1.0, 0.5)
    assert fields[15] == pytest.approx(math.pi / 2)


class Sink:
    def __init__(self) -> None:
        self.modes: list[str] = []
        self.states = []

    def on_heartbeat(self, time_s, flight_mode):
        self.modes.append(flight_mode)

    def on_state(self, state):
        self.states.append(state)


def _packed(msg, src_system=1, src_component=1):
    encoder = mav.MAVLink(None, srcSystem=src_system, srcComponent=src_component)
    msg.pack(encoder)
    return msg


def test_heartbeats_from_the_autopilot_are_decoded_and_others_ignored():
    backend = PymavlinkBackend(parse_url("udpout:127.0.0.1:14550"), "ardupilot", LinkConfig())
    sink = Sink()
    backend._sink = sink
    gcs = mav.MAVLink_heartbeat_message(mav.MAV_TYPE_GCS, mav.MAV_AUTOPILOT_INVALID, 0, 0, 0, 3)
    backend._handle(_packed(gcs, src_system=255, src_component=190))
    assert sink.modes == []
    hb = mav.MAVLink_heartbeat_message(mav.MAV_TYPE_QUADROTOR, mav.MAV_AUTOPILOT_ARDUPILOTMEGA, 1 | 128, 4, 4, 3)
    backend._handle(_packed(hb))
    assert sink.modes == [FlightMode.GUIDED] and sink.states[-1].armed
    att = mav.MAVLink_attitude_message(0, 0.0, 0.0, -math.pi / 2, 0.0, 0.0, 0.0)
    backend._handle(_packed(att))
    assert sink.states[-1].yaw_deg == pytest.approx(270.0)  # heading in [0, 360)


def test_a_vehicle_running_another_autopilot_is_flagged():
    backend = PymavlinkBackend(parse_url("udpout:127.0.0.1:14550"), "px4", LinkConfig())
    backend._sink = Sink()
    hb = mav.MAVLink_heartbeat_message(mav.MAV_TYPE_QUADROTOR, mav.MAV_AUTOPILOT_ARDUPILOTMEGA, 1, 4, 4, 3)
    backend._handle(_packed(hb))
    assert backend._wrong_autopilot == "MAV_AUTOPILOT_ARDUPILOTMEGA"
    assert not backend._heartbeat_seen.is_set()


def test_rates_are_requested_after_connecting():
    backend, fake = make_backend("ardupilot", lambda c, a: [])
    backend._request_streams()
    intervals = {int(p[0]): p[1] for c, _, p in fake.commands if c == mav.MAV_CMD_SET_MESSAGE_INTERVAL}
    assert intervals[mav.MAVLINK_MSG_ID_ATTITUDE] == 50_000  # 20 Hz
    assert intervals[mav.MAVLINK_MSG_ID_EKF_STATUS_REPORT] == 500_000
    assert intervals[mav.MAVLINK_MSG_ID_HEARTBEAT] == 100_000  # 10 Hz: a takeover shows within 0.1 s
    assert any(c == mav.MAV_CMD_REQUEST_MESSAGE and p[0] == mav.MAVLINK_MSG_ID_HOME_POSITION
               for c, _, p in fake.commands)
    backend, fake = make_backend("px4", lambda c, a: [])
    backend._request_streams()  # PX4 streams by itself: only the HEARTBEAT rate and home
    intervals = {int(p[0]): p[1] for c, _, p in fake.commands if c == mav.MAV_CMD_SET_MESSAGE_INTERVAL}
    assert intervals == {mav.MAVLINK_MSG_ID_HEARTBEAT: 100_000}
