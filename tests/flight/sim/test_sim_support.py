"""A raw pymavlink client for the simulated-autopilot tests (no link code involved), and a sim factory.

Imported by the tests/flight/sim/test_sim_*.py files; it holds no tests itself.
"""

from __future__ import annotations

import math
import threading
import time
from collections import Counter

from pymavlink import mavutil

from flight.sim.autopilot import SimAutopilot, SimConfig

mav = mavutil.mavlink


def make_sim(autopilot: str, **overrides) -> SimAutopilot:
    """A started sim on ephemeral loopback ports, fast boot and estimator, 10x speed-up unless overridden."""
    settings = {
        "autopilot": autopilot,
        "listen": ("udp:127.0.0.1:0", "tcp:127.0.0.1:0"),
        "speedup": 10.0,
        "boot_delay_s": 0.2,
        "ekf_gps_delay_s": 0.5,
        "gps_fix_delay_s": 0.3,
    }
    settings.update(overrides)
    return SimAutopilot(SimConfig(**settings)).start()


class RawClient:
    """A GCS-like pymavlink connection: sends one heartbeat so the sim knows us, then asks and listens."""

    def __init__(self, sim: SimAutopilot, transport: str = "udp") -> None:
        self.conn = mavutil.mavlink_connection(
            sim.url("pymavlink", transport), source_system=255, source_component=190, autoreconnect=False
        )
        self.heartbeat()
        self._lock = threading.Lock()

    def heartbeat(self) -> None:
        self.conn.mav.heartbeat_send(mav.MAV_TYPE_GCS, mav.MAV_AUTOPILOT_INVALID, 0, 0, 0)

    def recv(self, types: str | list[str], timeout_s: float = 5.0, cond=None):
        deadline = time.monotonic() + timeout_s
        while True:
            remaining = deadline - time.monotonic()
            if remaining <= 0:
                return None
            msg = self.conn.recv_match(type=types, blocking=True, timeout=min(remaining, 0.2))
            if msg is not None and (cond is None or cond(msg)):
                return msg

    def fresh(self, types: str | list[str], timeout_s: float = 5.0, cond=None):
        """The next matching message sent after this call (the socket backlog is dropped first)."""
        self.drain()
        return self.recv(types, timeout_s, cond)

    def collect(self, duration_s: float, types: str | list[str] | None = None) -> list:
        out = []
        deadline = time.monotonic() + duration_s
        while time.monotonic() < deadline:
            msg = self.conn.recv_match(type=types, blocking=True, timeout=0.05)
            if msg is not None:
                out.append(msg)
        return out

    def count(self, duration_s: float) -> Counter:
        return Counter(m.get_type() for m in self.collect(duration_s))

    def drain(self) -> None:
        while self.conn.recv_match(blocking=False) is not None:
            pass

    def command(self, command: int, *params: float, timeout_s: float = 5.0) -> int | None:
        p = list(params) + [0.0] * (7 - len(params))
        self.drain()
        self.conn.mav.command_long_send(1, 1, command, 0, *p)
        ack = self.recv("COMMAND_ACK", timeout_s, cond=lambda m: m.command == command)
        return None if ack is None else ack.result

    def command_int(self, command: int, *params: float, frame: int = 0, timeout_s: float = 5.0) -> int | None:
        p = list(params) + [0.0] * (7 - len(params))
        self.drain()
        self.conn.mav.command_int_send(
            1, 1, frame, command, 0, 0, p[0], p[1], p[2], p[3], int(p[4]), int(p[5]), p[6]
        )
        ack = self.recv("COMMAND_ACK", timeout_s, cond=lambda m: m.command == command)
        return None if ack is None else ack.result

    def set_mode_px4(self, main: int, sub: int = 0) -> int | None:
        return self.command(mav.MAV_CMD_DO_SET_MODE, mav.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, main, sub)

    def set_mode_ap(self, number: int) -> int | None:
        return self.command(mav.MAV_CMD_DO_SET_MODE, mav.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, number)

    def velocity(
        self, frame: int, vx: float = 0.0, vy: float = 0.0, vz: float = 0.0, yaw_rate_deg_s: float = 0.0
    ):
        mask = 0b0000_0111_1100_0111 | (
            1 << 10
        )  # ignore position, acceleration, yaw; use velocity + yaw rate
        self.conn.mav.set_position_target_local_ned_send(
            0, 1, 1, frame, mask, 0, 0, 0, vx, vy, vz, 0, 0, 0, 0, math.radians(yaw_rate_deg_s)
        )

    def position(self, frame: int, x: float, y: float, z: float):
        mask = 0b0000_1111_1111_1000  # position only
        self.conn.mav.set_position_target_local_ned_send(
            0, 1, 1, frame, mask, x, y, z, 0, 0, 0, 0, 0, 0, 0, 0
        )

    def close(self) -> None:
        self.conn.close()


class Streamer:
    """Sends a velocity setpoint at a fixed wall rate from a thread (the sender a link would run)."""

    def __init__(self, client: RawClient, frame: int, rate_hz: float = 50.0) -> None:
        self.client = client
        self.frame = frame
        self.period_s = 1.0 / rate_hz
        self.command = (0.0, 0.0, 0.0, 0.0)
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)

    def start(self) -> Streamer:
        self._thread.start()
        return self

    def _run(self) -> None:
        while not self._stop.is_set():
            self.client.velocity(self.frame, *self.command)
            self._stop.wait(self.period_s)

    def stop(self) -> None:
        self._stop.set()
        self._thread.join(timeout=2.0)


def wait_sim(sim: SimAutopilot, sim_seconds: float, timeout_s: float = 20.0) -> None:
    target = sim.sim_time_s + sim_seconds
    assert sim.wait_until(lambda s: s.sim_time_s >= target, timeout_s), "simulated time did not advance"
