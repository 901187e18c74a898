"""The flight link against the simulated autopilot, per backend and the personalities it serves.

mavsdk+px4, pymavlink+ardupilot, pymavlink+px4 (and mavsdk+ardupilot) on ephemeral loopback ports, with a 3x speed-up.
"""
from __future__ import annotations

import math
import random
import socket
import time

import pytest

from flight.control.history import wrap_deg
from flight.control.types import (
    BadUrl,
    CommandRejected,
    ConfigError,
    FlightMode,
    LinkTimeout,
    VelocityBodyCmd,
)
from flight.link.config import LinkConfig
from flight.link.connection import connect
from flight.link.sender import FlightLink
from flight.sim.autopilot import SimAutopilot, SimConfig

COMBOS = [("mavsdk", "px4"), ("pymavlink", "ardupilot"), ("pymavlink", "px4"), ("mavsdk", "ardupilot")]
IDS = [f"{b}-{a}" for b, a in COMBOS]
SPEEDUP = 3.0
TAKEOFF_ALT_M = 3.0
# The pilot's mode switch position for each autopilot, and the hold mode stop_follow must leave it in.
PILOT_MODE = {"px4": "POSCTL", "ardupilot": "LOITER"}
HOLD_MODE = {"px4": FlightMode.HOLD, "ardupilot": FlightMode.BRAKE}


def start_sim(autopilot: str, listen: tuple[str, ...] = ("udp:127.0.0.1:0",), **extra) -> SimAutopilot:
    # PX4's offboard-loss time is simulated time: 2 s at 3x leaves a loaded CI machine 0.67 s of sender stall.
    params = {"COM_OF_LOSS_T": 2.0} if autopilot == "px4" else {}
    cfg = {"speedup": SPEEDUP, "boot_delay_s": 0.2, "ekf_gps_delay_s": 0.6, "params": params, **extra}
    return SimAutopilot(SimConfig(autopilot=autopilot, listen=listen, **cfg)).start()


@pytest.fixture(params=COMBOS, ids=IDS)
def combo(request):
    return request.param


@pytest.fixture
def sim(combo):
    s = start_sim(combo[1])
    yield s
    s.stop()


def open_link(sim: SimAutopilot, combo, **cfg) -> FlightLink:
    backend, autopilot = combo
    return connect(sim.url(backend=backend), autopilot=autopilot, backend=backend, connect_timeout_s=5.0, **cfg)


@pytest.fixture
def flying(sim, combo):
    """A link to a simulated vehicle hovering at TAKEOFF_ALT_M, not yet following."""
    link = open_link(sim, combo, link_loss_s=0.6)
    link.wait_ready(10.0)
    link.arm_and_takeoff(TAKEOFF_ALT_M, timeout_s=20.0)
    yield link
    link.close()


def fly(link: FlightLink, cmd: VelocityBodyCmd, wall_s: float, rate_hz: float = 25.0) -> None:
    """The application's side: a fresh command at rate_hz for wall_s seconds."""
    end = time.monotonic() + wall_s
    while time.monotonic() < end:
        link.send(cmd)
        time.sleep(1.0 / rate_hz)


def horizontal_speed(sim: SimAutopilot) -> float:
    t = sim.truth()
    return math.hypot(t.vn_m_s, t.ve_m_s)


def test_connect_and_telemetry(sim, combo):
    with open_link(sim, combo) as link:
        link.wait_ready(10.0)
        assert sim.wait_until(lambda s: True, 0.1)
        time.sleep(0.3)
        st = link.state()
        deadline = time.monotonic() + 3.0  # BATTERY_STATUS comes at 0.5 Hz on PX4: wait for the first one
        while not math.isfinite(st.battery_remaining_frac) and time.monotonic() < deadline:
            time.sleep(0.05)
            st = link.state()
        assert st.position_valid and st.home_valid
        assert st.home_lat_deg == pytest.approx(sim.config.home_lat_deg, abs=1e-6)
        assert all(math.isfinite(v) for v in st.ned_position_m + st.ned_velocity_m_s)
        assert 0.0 <= st.yaw_deg < 360.0 and math.isfinite(st.roll_deg)
        assert st.flight_mode == sim.mode and not st.armed and not st.in_air
        assert st.gps_fix_type >= 3 and 0.0 < st.battery_remaining_frac <= 1.0
        assert len(link.history) > 3
        assert link.history.yaw_at(time.monotonic() - 0.1) == pytest.approx(sim.truth().yaw_deg, abs=1.0)


def test_follow_moves_along_heading_and_positive_yaw_rate_turns_clockwise(flying, sim, combo):
    link = flying
    n_before = len(sim.setpoints)
    link.start_follow()
    assert link.following and sim.mode == link._backend.follow_mode
    if combo[1] == "px4":  # setpoint-first: the sim's PX4 refuses OFFBOARD without them, and we sent them
        assert len(sim.setpoints) > n_before
    yaw0 = sim.truth().yaw_deg
    fly(link, VelocityBodyCmd(yawspeed_deg_s=30.0), 1.0)
    yaw1 = sim.truth().yaw_deg
    assert wrap_deg(yaw1 - yaw0) > 30.0  # clockwise seen from above = heading increases
    fly(link, VelocityBodyCmd(), 0.6)  # stop turning
    t0 = sim.truth()
    fly(link, VelocityBodyCmd(forward_m_s=2.0), 1.2)
    t1 = sim.truth()
    dn, de = t1.north_m - t0.north_m, t1.east_m - t0.east_m
    assert math.hypot(dn, de) > 2.0
    course_deg = math.degrees(math.atan2(de, dn)) % 360.0
    assert abs(wrap_deg(course_deg - t0.yaw_deg)) < 15.0
    assert abs(t1.down_m - t0.down_m) < 0.5


def test_pilot_takeover_is_detected_fast_and_nothing_is_sent_after_it(flying, sim, combo):
    link = flying
    link.start_follow()
    # start_follow returns just after a HEARTBEAT: a random pause keeps the change out of phase with the beats
    fly(link, VelocityBodyCmd(forward_m_s=1.0), 0.3 + random.uniform(0.0, 0.4))
    t_change = time.monotonic()
    assert sim.pilot_mode_change(PILOT_MODE[combo[1]])
    assert link.events.pilot_takeover.wait(2.0)
    t_detect = link.stats()["takeover_at_s"]  # timed in the link's receive thread, not at this thread's wake-up
    assert t_detect - t_change < 0.2
    assert not link.following
    fly(link, VelocityBodyCmd(forward_m_s=1.0), 0.6)  # the application keeps sending: nothing goes out
    # Packets already in flight at detection may land a few ms later; a 50 ms allowance covers them.
    late = [r for r in sim.setpoints if r.wall_time_s > t_detect + 0.05]
    assert late == [], f"{len(late)} setpoints reached the vehicle after the takeover"
    link.stop_follow()
    link.close()  # neither may override the pilot
    assert sim.mode == FlightMode.POSCTL if combo[1] == "px4" else sim.mode == FlightMode.LOITER


def test_link_loss_is_detected_within_the_configured_time(flying, sim, combo):
    link = flying
    link.start_follow()
    fly(link, VelocityBodyCmd(), 0.3)
    t_drop = time.monotonic()
    sim.drop_link(1.2)
    assert link.events.link_lost.wait(2.0)
    stats = link.stats()
    # Timed inside the link (not at this thread's wake-up, which a loaded machine delays): within one sender
    # period (50 ms) of the configured time after the last HEARTBEAT, plus scheduling slack.
    assert stats["link_lost_at_s"] - stats["last_heartbeat_s"] <= link.config.link_loss_s + 0.15
    assert stats["link_lost_at_s"] - t_drop <= link.config.link_loss_s + 0.15
    deadline = time.monotonic() + 3.0
    while link.events.link_lost.is_set() and time.monotonic() < deadline:
        link.send(VelocityBodyCmd())
        time.sleep(0.05)
    assert not link.events.link_lost.is_set()
    assert link.stats()["link_losses"] >= 1  # a machine stalled > link_loss_s after the return may count another


def test_stale_command_turns_into_zero_velocity(flying, sim, combo):
    link = flying
    link.start_follow()
    fly(link, VelocityBodyCmd(forward_m_s=2.0), 0.8)
    assert horizontal_speed(sim) > 1.0
    t_last = time.monotonic()  # the application hangs from here on
    time.sleep(link.config.command_timeout_s + 0.7)
    after = [r for r in sim.setpoints if r.wall_time_s > t_last + link.config.command_timeout_s + 0.1]
    assert after, "the stream must go on (zero velocity), not stop"
    assert all(abs(r.fields.get("vx", 0.0)) < 1e-6 and abs(r.fields.get("vy", 0.0)) < 1e-6 for r in after)
    assert sim.wait_until(lambda s: horizontal_speed(s) < 0.2, 3.0)
    assert link.stats()["stale_decays"] >= 1
    assert link.following and sim.mode == link._backend.follow_mode


def test_stop_follow_leaves_the_vehicle_holding(flying, sim, combo):
    link = flying
    link.start_follow()
    fly(link, VelocityBodyCmd(forward_m_s=2.0), 0.8)
    link.stop_follow()
    assert not link.following
    assert sim.mode == HOLD_MODE[combo[1]]
    assert sim.wait_until(lambda s: horizontal_speed(s) < 0.2, 3.0)
    t0 = sim.truth()
    n = len(sim.setpoints)
    time.sleep(0.8)
    t1 = sim.truth()
    assert math.hypot(t1.north_m - t0.north_m, t1.east_m - t0.east_m) < 0.5
    assert t1.down_m < -TAKEOFF_ALT_M + 0.8  # still up there
    assert len(sim.setpoints) == n  # and nothing streams any more (nor MAVSDK's own re-send)


def test_refused_mode_change_raises_command_rejected(flying, sim, combo):
    link = flying
    sim.reject_next_command(176)  # MAV_CMD_DO_SET_MODE
    with pytest.raises(CommandRejected) as info:
        link.start_follow()
    assert "DENIED" in str(info.value.result)
    assert link.events.command_rejected.is_set()
    assert not link.following
    link.start_follow()  # the next try is accepted
    assert link.following


@pytest.mark.parametrize("backend", ["mavsdk", "pymavlink"])
def test_bad_url_names_the_url_and_the_accepted_forms(backend):
    with pytest.raises(BadUrl) as info:
        connect("udp//127.0.0.1:14540", autopilot="px4", backend=backend)
    assert "'udp//127.0.0.1:14540'" in str(info.value) and "udpin://HOST:PORT" in str(info.value)


def _free_port(kind: int) -> int:
    with socket.socket(socket.AF_INET, kind) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.mark.parametrize("backend", ["mavsdk", "pymavlink"])
def test_unreachable_vehicle_times_out_naming_the_heartbeat(backend):
    port = _free_port(socket.SOCK_DGRAM)
    t0 = time.monotonic()
    with pytest.raises(LinkTimeout, match="HEARTBEAT"):
        connect(f"udpout://127.0.0.1:{port}", autopilot="px4", backend=backend, connect_timeout_s=0.8)
    assert time.monotonic() - t0 < 5.0


@pytest.mark.parametrize("backend", ["mavsdk", "pymavlink"])
def test_closed_tcp_port_gives_a_clear_error(backend):
    port = _free_port(socket.SOCK_STREAM)
    with pytest.raises(LinkTimeout, match=str(port)):
        connect(f"tcpout://127.0.0.1:{port}", autopilot="ardupilot", backend=backend, connect_timeout_s=0.8)


def test_wrong_autopilot_is_named():
    sim = start_sim("ardupilot")
    try:
        with pytest.raises(ConfigError, match="ARDUPILOT"):
            connect(sim.url(backend="pymavlink"), autopilot="px4", backend="pymavlink", connect_timeout_s=3.0)
    finally:
        sim.stop()


@pytest.mark.parametrize(("backend", "autopilot"), [("mavsdk", "px4"), ("pymavlink", "ardupilot")])
def test_tcp_transport(backend, autopilot):
    sim = start_sim(autopilot, listen=("tcp:127.0.0.1:0",))
    try:
        url = sim.url(backend=backend, transport="tcp")
        with connect(url, autopilot=autopilot, backend=backend, config=LinkConfig(connect_timeout_s=5.0)) as link:
            link.wait_ready(10.0)
            assert link.state().home_valid
    finally:
        sim.stop()


def test_ardupilot_arming_waits_for_the_ekf_and_names_it():
    sim = start_sim("ardupilot", ekf_gps_delay_s=600.0)
    try:
        with connect(sim.url(backend="pymavlink"), autopilot="ardupilot", connect_timeout_s=5.0) as link:
            with pytest.raises(LinkTimeout, match="EKF using GPS"):
                link.arm_and_takeoff(TAKEOFF_ALT_M, timeout_s=1.5)
            assert not sim.armed
    finally:
        sim.stop()


@pytest.mark.parametrize("backend", ["mavsdk", "pymavlink"])
def test_udpin_like_px4_sitl_pushing_to_us(backend):
    port = _free_port(socket.SOCK_DGRAM)  # the sim pushes to it, as PX4 SITL pushes to 14540
    sim = start_sim("px4", gcs_out=(f"udp:127.0.0.1:{port}",))
    try:
        with connect(f"udpin://127.0.0.1:{port}", autopilot="px4", backend=backend, connect_timeout_s=5.0) as link:
            link.wait_ready(10.0)
            link.arm_and_takeoff(TAKEOFF_ALT_M, timeout_s=20.0)
            link.start_follow()
            assert sim.mode == FlightMode.OFFBOARD
            link.stop_follow()
            assert sim.mode == FlightMode.HOLD
    finally:
        sim.stop()


@pytest.mark.parametrize(("backend", "autopilot"), [("mavsdk", "px4"), ("pymavlink", "ardupilot")])
def test_mode_changes_survive_packet_loss(backend, autopilot):
    sim = start_sim(autopilot)
    try:
        with connect(sim.url(backend=backend), autopilot=autopilot, backend=backend, connect_timeout_s=5.0,
                     command_ack_timeout_s=0.3, command_retries=5) as link:
            link.wait_ready(10.0)
            link.arm_and_takeoff(TAKEOFF_ALT_M, timeout_s=20.0)
            sim.set_packet_loss(0.3)  # each COMMAND_LONG or its ACK lost 30 % of the time: retries must cope
            link.start_follow()
            assert sim.mode == link._backend.follow_mode
            link.stop_follow()
            assert sim.mode == HOLD_MODE[autopilot]
    finally:
        sim.stop()
