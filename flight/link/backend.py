"""The seam between the flight link and its backends: the Protocols each side implements and shared helpers.

A backend (MAVSDK or pymavlink) implements LinkBackend and reports telemetry to a TelemetrySink (the FlightLink).
"""
from __future__ import annotations

import dataclasses
import logging
import threading
import time
from collections.abc import Callable
from typing import Any, Protocol

from flight.control.types import VehicleState, VelocityBodyCmd

log = logging.getLogger("flight.link.sender")

PROGRESS_EVERY_S = 5.0  # while connecting: one line this often saying what is awaited
TCP_REFUSED_RETRY_S = 10.0  # a refused TCP port is retried this long (an autopilot still starting), then fails


class ConnectProgress:
    """Progress lines while waiting for the vehicle: what is awaited, elapsed / allowed time, what to check."""

    def __init__(self, what: str, timeout_s: float, check: str, clock: Callable[[], float] = time.monotonic,
                 every_s: float = PROGRESS_EVERY_S) -> None:
        self.what = what
        self.timeout_s = timeout_s
        self.check = check
        self._clock = clock
        self._every_s = every_s
        self._start = clock()
        self._next = self._start + every_s
        self.lines = 0

    def tick(self, detail: str = "") -> None:
        now = self._clock()
        if now < self._next:
            return
        self._next = now + self._every_s
        self.lines += 1
        log.warning("waiting for %s%s: %.0f s of %.0f s; %s", self.what, f" ({detail})" if detail else "",
                    now - self._start, self.timeout_s, self.check)


class TelemetrySink(Protocol):
    """What a backend reports to the link (called from the backend's receive thread)."""

    def on_heartbeat(self, time_s: float, flight_mode: str) -> None: ...

    def on_state(self, state: VehicleState) -> None: ...


class LinkBackend(Protocol):
    """One autopilot connection through one library. Blocking calls; the link owns the threads and the policy."""

    name: str  # "mavsdk" | "pymavlink"
    autopilot: str  # "px4" | "ardupilot"
    follow_mode: str  # the FlightMode that means "following": OFFBOARD (PX4) or GUIDED (ArduPilot)

    def open(self, sink: TelemetrySink, timeout_s: float) -> None:
        """Connect and wait for the first autopilot HEARTBEAT; raise LinkTimeout naming what is missing."""

    def readiness(self) -> dict[str, bool]:
        """What wait_ready waits for: heartbeat, position, home (each True once seen valid)."""

    def ekf_uses_gps(self) -> bool:
        """True once the estimator navigates on GPS (ArduPilot arms in GUIDED only then)."""

    def send_setpoint(self, cmd: VelocityBodyCmd) -> None:
        """Transmit one body-velocity + yaw-rate setpoint now."""

    def stop_setpoints(self) -> None:
        """Make sure the library itself re-sends nothing (MAVSDK's own offboard re-send)."""

    def set_mode(self, mode: str) -> None:
        """Switch to a FlightMode name (OFFBOARD, GUIDED, HOLD, BRAKE, LOITER, RTL, LAND); CommandRejected on refusal."""

    def arm(self) -> None:
        """Arm, in the mode the backend takes off from (pymavlink+ArduPilot: GUIDED); CommandRejected on refusal."""

    def takeoff(self, alt_m: float) -> None:
        """Command a take-off to alt_m above home; CommandRejected on refusal."""

    def close(self) -> None:
        """Release sockets and threads. Idempotent."""


class StateAssembler:
    """Accumulates telemetry fields from separate messages into VehicleState snapshots (thread-safe)."""

    def __init__(self, clock: Callable[[], float]) -> None:
        self._clock = clock
        self._lock = threading.Lock()
        self._state = VehicleState(time_s=clock())

    def update(self, **fields: Any) -> VehicleState:
        with self._lock:
            self._state = dataclasses.replace(self._state, time_s=self._clock(), **fields)
            return self._state

    def get(self) -> VehicleState:
        with self._lock:
            return self._state

