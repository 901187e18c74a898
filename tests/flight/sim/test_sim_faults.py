"""Fault injection of the simulated autopilot (link drop, latency, loss, pilot mode switch, battery, rejection,
refused mode), plus GCS push, configuration errors and the `followme sim-autopilot` command line."""

from __future__ import annotations

import socket
import time

import pytest

from flight.control.types import ConfigError
from flight.sim import cli
from flight.sim.autopilot import SimAutopilot, SimConfig
from flight.sim.faults import parse_fault
from flight.sim.personality import px4_custom_mode
from tests.flight.sim.test_sim_support import RawClient, Streamer, make_sim, mav, wait_sim


@pytest.fixture
def px4():
    sim = make_sim("px4")
    client = RawClient(sim)
    assert client.recv("HEARTBEAT", 5.0) is not None
    yield sim, client
    client.close()
    sim.stop()


def test_sim_fault_drop_link_silences_both_directions_then_recovers(px4):
    sim, client = px4
    sim.drop_link(3.0)
    client.collect(0.05)  # what was already on the wire
    assert (
        client.command(mav.MAV_CMD_REQUEST_MESSAGE, mav.MAVLINK_MSG_ID_AUTOPILOT_VERSION, timeout_s=0.3)
        is None
    )
    assert client.collect(0.2) == []
    assert client.recv("HEARTBEAT", 5.0) is not None  # back after the drop
    assert client.command(mav.MAV_CMD_REQUEST_MESSAGE, mav.MAVLINK_MSG_ID_AUTOPILOT_VERSION) == 0
    assert sim.faults.dropped_packets > 0


def test_sim_fault_drop_link_forever_until_restored(px4):
    sim, client = px4
    sim.drop_link(None)
    client.collect(0.1)
    assert client.collect(0.4) == []
    sim.restore_link()
    assert client.recv("HEARTBEAT", 3.0) is not None


def test_sim_fault_latency_delays_both_directions(px4):
    sim, client = px4
    sim.set_latency(0.25)
    client.drain()
    started = time.monotonic()
    assert client.command(mav.MAV_CMD_REQUEST_MESSAGE, mav.MAVLINK_MSG_ID_AUTOPILOT_VERSION) == 0
    round_trip_s = time.monotonic() - started
    assert 0.5 <= round_trip_s < 2.5


def test_sim_fault_packet_loss_drops_about_that_fraction(px4):
    sim, client = px4
    sim.set_packet_loss(0.5)
    client.collect(0.1)
    times = [m.time_boot_ms for m in client.collect(1.0, "ATTITUDE")]
    expected = (times[-1] - times[0]) / 20.0 + 1  # ATTITUDE at 50 Hz of simulated time
    assert 0.3 <= len(times) / expected <= 0.7
    assert sim.faults.lost_packets > 0


def test_sim_fault_pilot_mode_change_looks_like_an_rc_switch(px4):
    sim, client = px4
    assert sim.wait_until(lambda s: s.position_valid, 10.0)
    stream = Streamer(client, mav.MAV_FRAME_BODY_NED).start()
    try:
        assert sim.wait_until(lambda s: len(s.setpoints) >= 3, 5.0)
        assert client.set_mode_px4(6) == 0
        client.drain()
        assert sim.pilot_mode_change("POSCTL") is True
        msgs = client.collect(0.3)
        beats = [m for m in msgs if m.get_type() == "HEARTBEAT"]
        assert beats and beats[-1].custom_mode == px4_custom_mode(3)
        assert not [m for m in msgs if m.get_type() == "COMMAND_ACK"]  # nobody sent a command
        wait_sim(sim, 2.0)
        assert sim.autopilot_mode == "POSCTL"  # setpoints still arriving do not pull it back
    finally:
        stream.stop()
    with pytest.raises(ConfigError):
        sim.pilot_mode_change("NO_SUCH_MODE")


def test_sim_fault_pilot_mode_change_refused_like_the_autopilot():
    sim = make_sim("ardupilot", ekf_gps_delay_s=60.0)
    try:
        assert sim.wait_until(lambda s: s.sim_time_s > 0.5, 5.0)
        assert sim.pilot_mode_change("AUTO") is False  # no mission
        assert sim.autopilot_mode == "STABILIZE"
        assert sim.pilot_mode_change("ALT_HOLD") is True and sim.mode == "ALTCTL"
    finally:
        sim.stop()


def test_sim_fault_low_battery_reported_and_warned(px4):
    sim, client = px4
    sim.set_battery(0.10)
    status = client.fresh("SYS_STATUS", 3.0)
    assert status.battery_remaining == 10
    battery = client.fresh("BATTERY_STATUS", 5.0)
    assert battery.battery_remaining == 10 and battery.voltages[0] < 14500
    sim.set_battery(0.04)
    text = client.recv("STATUSTEXT", 3.0, cond=lambda m: "battery" in m.text.lower())
    assert text is not None and "Emergency" in text.text
    assert client.fresh("HEARTBEAT", 3.0).system_status == mav.MAV_STATE_CRITICAL
    with pytest.raises(ConfigError):
        sim.set_battery(1.5)


def test_sim_fault_reject_next_command(px4):
    sim, client = px4
    assert sim.wait_until(lambda s: s.position_valid, 10.0)
    sim.reject_next_command(mav.MAV_CMD_COMPONENT_ARM_DISARM)
    assert (
        client.command(mav.MAV_CMD_REQUEST_MESSAGE, mav.MAVLINK_MSG_ID_AUTOPILOT_VERSION) == 0
    )  # other id: fine
    assert client.command(mav.MAV_CMD_COMPONENT_ARM_DISARM, 1) == mav.MAV_RESULT_DENIED
    assert not sim.armed
    assert client.command(mav.MAV_CMD_COMPONENT_ARM_DISARM, 1) == 0 and sim.armed
    sim.reject_next_command()
    assert client.command(mav.MAV_CMD_COMPONENT_ARM_DISARM, 0) == mav.MAV_RESULT_DENIED


def test_sim_fault_refuse_mode_denies_it_from_every_source():
    # POSCTL (main mode 3): needs no setpoint stream, so only the injected refusal can deny it
    sim = make_sim("px4", faults=(parse_fault("0.5:refuse_mode:POSCTL"),))
    client = RawClient(sim)
    try:
        assert sim.wait_until(lambda s: s.sim_time_s > 1.0 and s.position_valid, 5.0)
        assert client.set_mode_px4(3) == mav.MAV_RESULT_DENIED
        assert sim.pilot_mode_change("POSCTL") is False and sim.autopilot_mode != "POSCTL"
        text = client.recv("STATUSTEXT", 3.0, cond=lambda m: "POSCTL" in m.text)
        assert text is not None and "not available" in text.text
        assert client.set_mode_px4(2) == 0 and sim.autopilot_mode == "ALTCTL"  # other modes are fine
        sim.refuse_mode("POSCTL", refuse=False)
        assert client.set_mode_px4(3) == 0 and sim.autopilot_mode == "POSCTL"
    finally:
        client.close()
        sim.stop()


def test_sim_gcs_out_pushes_telemetry_unasked():
    listener = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    listener.bind(("127.0.0.1", 0))
    listener.settimeout(5.0)
    port = listener.getsockname()[1]
    sim = make_sim("px4", gcs_out=(f"udp:127.0.0.1:{port}",))
    try:
        parser = mav.MAVLink(None)
        kinds = set()
        deadline = time.monotonic() + 5.0
        while time.monotonic() < deadline and not {"HEARTBEAT", "ATTITUDE"} <= kinds:
            data, _ = listener.recvfrom(65535)
            kinds |= {m.get_type() for m in parser.parse_buffer(data) or []}
        assert {"HEARTBEAT", "ATTITUDE"} <= kinds
    finally:
        sim.stop()
        listener.close()


@pytest.mark.parametrize(
    "kwargs",
    [
        {"autopilot": "inav"},
        {"listen": ("udp:192.168.1.2:14540",)},
        {"gcs_out": ("udp:10.0.0.5:14550",)},
        {"gcs_out": ("tcp:127.0.0.1:14550",)},
        {"listen": ("serial:/dev/ttyUSB0",)},
        {"speedup": 0.0},
        {"boot_delay_s": -1.0},
        {"params": {"NOT_A_PARAM": 1.0}},
        {"listen": ()},
    ],
)
def test_sim_config_rejects_bad_values_naming_the_key(kwargs):
    with pytest.raises(ConfigError) as info:
        SimConfig(**kwargs)
    key = next(iter(kwargs))
    assert key.split("_")[0] in str(info.value) or "autopilot" in str(info.value)


def test_sim_url_spelling_per_backend(px4):
    sim, _ = px4
    udp_port, tcp_port = sim.endpoints["udp"][1], sim.endpoints["tcp"][1]
    assert sim.url("mavsdk", "udp") == f"udpout://127.0.0.1:{udp_port}"
    assert sim.url("pymavlink", "udp") == f"udpout:127.0.0.1:{udp_port}"
    assert sim.url("mavsdk", "tcp") == f"tcpout://127.0.0.1:{tcp_port}"
    assert sim.url("pymavlink", "tcp") == f"tcp:127.0.0.1:{tcp_port}"
    with pytest.raises(ConfigError):
        sim.url("grpc")


def test_sim_parse_fault_forms_and_errors():
    assert parse_fault("30:drop:5").arg == "5"
    assert parse_fault("10:mode:POSCTL").kind == "mode"
    assert parse_fault("0:drop").arg == ""
    assert parse_fault("0:refuse_mode:OFFBOARD").arg == "OFFBOARD"
    for bad in ("drop", "x:drop:1", "5:explode", "5:loss:2", "5:mode", "5:reject:arm", "5:refuse_mode"):
        with pytest.raises(ConfigError):
            parse_fault(bad)
    with pytest.raises(ConfigError, match="NO_SUCH_MODE"):  # the mode is checked against the personality
        SimConfig(autopilot="px4", faults=(parse_fault("5:refuse_mode:NO_SUCH_MODE"),))


def test_sim_scheduled_fault_applies_at_its_sim_time():
    sim = make_sim("px4", faults=(parse_fault("1.0:battery:0.5"), parse_fault("1.5:mode:ALTCTL")))
    try:
        assert sim.wait_until(lambda s: s.sim_time_s > 2.0, 5.0)
        assert sim.truth().battery_frac == pytest.approx(0.5, abs=0.01)
        assert sim.autopilot_mode == "ALTCTL"
    finally:
        sim.stop()


def test_sim_cli_runs_for_a_duration(capsys):
    rc = cli.main(
        [
            "--autopilot",
            "ardupilot",
            "--listen",
            "udp:127.0.0.1:0",
            "--speedup",
            "5",
            "--duration-s",
            "0.5",
            "--status-every-s",
            "0",
            "--param",
            "SR0_POSITION=4",
        ]
    )
    out = capsys.readouterr().out
    assert rc == 0
    assert "simulated ardupilot listening on udp:127.0.0.1:" in out and "mode=" in out


def test_sim_cli_rejects_bad_options(capsys):
    with pytest.raises(SystemExit) as info:
        cli.main(["--listen", "udp:8.8.8.8:14540"])
    assert info.value.code == 2
    assert "not loopback" in capsys.readouterr().err


def test_sim_start_twice_on_the_same_port_fails_cleanly():
    first = make_sim("px4", listen=("udp:127.0.0.1:0",))
    try:
        port = first.endpoints["udp"][1]
        second = SimAutopilot(SimConfig(listen=(f"udp:127.0.0.1:{port}",)))
        with pytest.raises(OSError):
            second.start()
    finally:
        first.stop()


@pytest.mark.parametrize(
    ("autopilot", "modes"), [("px4", ("POSCTL", "ALTCTL")), ("ardupilot", ("ALT_HOLD", "ACRO"))]
)
def test_sim_heartbeat_on_mode_change_only_where_the_autopilot_does(autopilot, modes):
    sim = make_sim(autopilot, speedup=1.0)
    client = RawClient(sim)
    try:
        assert client.recv("HEARTBEAT", 5.0) is not None
        assert sim.wait_until(lambda s: s.position_valid, 5.0)
        client.drain()
        for i in range(6):
            assert sim.pilot_mode_change(modes[i % 2])
            time.sleep(0.15)
        beats = [m for m in client.collect(0.1) if m.get_type() == "HEARTBEAT"]
        if autopilot == "ardupilot":
            assert len(beats) >= 6  # one at once per change (ArduPilot since 2019)
        else:
            assert len(beats) <= 2  # PX4 beats at 1 Hz whatever happens
    finally:
        client.close()
        sim.stop()


def test_sim_heartbeat_rate_can_be_raised_with_set_message_interval(px4):
    _sim, client = px4
    assert client.command(mav.MAV_CMD_SET_MESSAGE_INTERVAL, mav.MAVLINK_MSG_ID_HEARTBEAT, 100_000) == 0
    client.collect(0.05)
    beats = client.collect(0.5, "HEARTBEAT")
    assert len(beats) >= 25  # 10 Hz of simulated time at 10x
