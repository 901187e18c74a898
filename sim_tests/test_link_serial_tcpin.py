"""The links the field configs use, end to end against the simulated autopilot: serial through a pseudo-terminal
pair at the field files' own URL and baud rate (the cable pulled mid-follow included), and tcpin (the link
listens on 127.0.0.1, ephemeral port; the autopilot calls in)."""
from __future__ import annotations

import math
import socket
import time
from pathlib import Path

import pytest
import yaml

from flight.control.types import FlightLinkError, FlightMode, VelocityBodyCmd
from flight.link.connection import connect
from flight.link.endpoint import parse_url
from flight.link.sender import FlightLink
from flight.sim.autopilot import SimAutopilot, SimConfig

ROOT = Path(__file__).resolve().parents[1]
FIELD = ["field_px4", "field_ardupilot"]
SPEEDUP = 3.0
HOLD_MODE = {"px4": FlightMode.HOLD, "ardupilot": FlightMode.BRAKE}


def field_link(name: str) -> dict:
    with open(ROOT / "config" / f"{name}.yaml", encoding="utf-8") as fh:
        return yaml.safe_load(fh)["link"]


def start_sim(autopilot: str, listen: str) -> SimAutopilot:
    params = {"COM_OF_LOSS_T": 2.0} if autopilot == "px4" else {}  # simulated s: 0.67 s wall at 3x
    return SimAutopilot(SimConfig(autopilot=autopilot, listen=(listen,), speedup=SPEEDUP, boot_delay_s=0.2,
                                  ekf_gps_delay_s=0.6, params=params)).start()


def fly(link: FlightLink, cmd: VelocityBodyCmd, wall_s: float) -> None:
    end = time.monotonic() + wall_s
    while time.monotonic() < end:
        link.send(cmd)
        time.sleep(0.04)


def take_off_and_follow(link: FlightLink) -> None:
    link.wait_ready(15.0)
    link.arm_and_takeoff(3.0, timeout_s=30.0)
    link.start_follow()


@pytest.mark.parametrize("station", FIELD)
def test_serial_at_the_field_baud_rate_and_the_cable_pulled_mid_follow(station: str) -> None:
    cfg = field_link(station)
    field_url, autopilot, backend = cfg["url"], cfg["autopilot"], cfg["backend"]
    endpoint = parse_url(field_url)
    assert endpoint.kind == "serial" and endpoint.baud == 921600
    sim = start_sim(autopilot, "pty")
    try:
        device = sim.endpoints["serial"][0]
        url = field_url.replace(endpoint.device, device)  # the field file's own spelling and baud, our pty
        assert parse_url(url).baud == endpoint.baud and parse_url(url).device == device
        link = connect(url, autopilot=autopilot, backend=backend, connect_timeout_s=10.0, link_loss_s=0.6)
        try:
            take_off_and_follow(link)
            fly(link, VelocityBodyCmd(forward_m_s=2.0), 1.2)
            truth = sim.truth()
            assert math.hypot(truth.vn_m_s, truth.ve_m_s) > 0.5  # the setpoints crossed the pty
            last = sim.setpoints[-1].fields  # vx, vy in the frame the backend chose (NED or body)
            assert math.hypot(last.get("vx", 0.0), last.get("vy", 0.0)) == pytest.approx(2.0, abs=0.05)

            sim.pull_cable()
            t_pull = time.monotonic()
            lost = False
            while time.monotonic() - t_pull < 5.0 and not lost:  # the application keeps commanding meanwhile
                link.send(VelocityBodyCmd(forward_m_s=2.0))
                lost = link.events.link_lost.wait(0.04)
            assert lost, "cable pulled: link loss not detected within 5 s"
            # The pipeline's reaction to link loss (app/pipeline/link_events.py: HOLDING, then the safe stop): zero
            # velocity, then hold. The hold request cannot reach the vehicle any more and says so with a typed error.
            with pytest.raises(FlightLinkError, match=HOLD_MODE[autopilot]):
                link.stop_follow()
            stats = link.stats()
            assert not link.following and not stats["following"]
            assert stats["last_sent_cmd"] == {"forward_m_s": 0.0, "right_m_s": 0.0, "down_m_s": 0.0,
                                              "yawspeed_deg_s": 0.0}
            sent = stats["setpoints_sent"]
            fly(link, VelocityBodyCmd(forward_m_s=2.0), 0.5)  # a late command from the application ...
            assert link.stats()["setpoints_sent"] == sent  # ... is never sent: the link stopped commanding
        finally:
            t0 = time.monotonic()
            link.close()
            assert time.monotonic() - t0 < 5.0
        # the autopilot's own failsafe takes over: PX4 leaves OFFBOARD after COM_OF_LOSS_T, ArduCopter's GUIDED
        # stops the vehicle after its 3 s timeout
        if autopilot == "px4":
            assert sim.wait_until(lambda s: s.mode != FlightMode.OFFBOARD, 10.0)
        else:
            assert sim.wait_until(lambda s: math.hypot(s.truth().vn_m_s, s.truth().ve_m_s) < 0.3, 15.0)
    finally:
        sim.stop()


def _free_loopback_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.mark.parametrize(("backend", "autopilot"), [("mavsdk", "px4"), ("pymavlink", "ardupilot")])
def test_tcpin_the_link_listens_and_the_autopilot_calls_in(backend: str, autopilot: str) -> None:
    port = _free_loopback_port()
    sim = start_sim(autopilot, f"tcpout:127.0.0.1:{port}")  # retries until the link listens
    try:
        url = f"tcpin://127.0.0.1:{port}" if backend == "mavsdk" else f"tcpin:127.0.0.1:{port}"
        assert parse_url(url).kind == "tcpin"
        with connect(url, autopilot=autopilot, backend=backend, connect_timeout_s=10.0) as link:
            take_off_and_follow(link)
            fly(link, VelocityBodyCmd(forward_m_s=2.0, yawspeed_deg_s=10.0), 1.2)
            assert sim.truth().yaw_rate_deg_s > 5.0 and math.hypot(sim.truth().vn_m_s, sim.truth().ve_m_s) > 0.5
            link.stop_follow()
            assert sim.wait_until(lambda s: s.mode == HOLD_MODE[autopilot], 5.0)
            assert link.stats()["last_sent_cmd"]["forward_m_s"] == 0.0
    finally:
        sim.stop()
