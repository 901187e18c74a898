"""Fault injection for the simulated autopilot: link drop, latency, packet loss, and scheduled faults for the CLI.

Network faults act on every packet in both directions; times here are wall-clock seconds (network properties).
"""

from __future__ import annotations

import math
import random
import threading
import time
from dataclasses import dataclass

from flight.control.checks import check_range
from flight.control.types import ConfigError


class NetworkFaults:
    """Thread-safe state of the injected network faults. The transports ask it about every packet."""

    def __init__(self, seed: int = 0, clock=time.monotonic) -> None:
        self._lock = threading.Lock()
        self._rng = random.Random(seed)
        self._clock = clock
        self._latency_s = 0.0
        self._loss_frac = 0.0
        self._drop_until_s: float | None = None  # wall time; math.inf = forever
        self.dropped_packets = 0
        self.lost_packets = 0

    def drop_link(self, duration_s: float | None) -> None:
        """Silence both directions for duration_s (None = until restore_link)."""
        if duration_s is not None:
            check_range("drop_link duration_s", duration_s, 0.0, math.inf)
        with self._lock:
            self._drop_until_s = math.inf if duration_s is None else self._clock() + duration_s

    def restore_link(self) -> None:
        with self._lock:
            self._drop_until_s = None

    def set_latency(self, latency_s: float) -> None:
        check_range("latency_s", latency_s, 0.0, 10.0)
        with self._lock:
            self._latency_s = float(latency_s)

    def set_packet_loss(self, frac: float) -> None:
        check_range("packet_loss", frac, 0.0, 1.0)
        with self._lock:
            self._loss_frac = float(frac)

    @property
    def latency_s(self) -> float:
        with self._lock:
            return self._latency_s

    @property
    def packet_loss(self) -> float:
        with self._lock:
            return self._loss_frac

    def _down_locked(self) -> bool:
        if self._drop_until_s is None:
            return False
        if self._clock() >= self._drop_until_s:
            self._drop_until_s = None
            return False
        return True

    def admit(self) -> float | None:
        """Decide one packet's fate: None = dropped or lost, else the extra delay (s) to apply."""
        with self._lock:
            if self._down_locked():
                self.dropped_packets += 1
                return None
            if self._loss_frac > 0.0 and self._rng.random() < self._loss_frac:
                self.lost_packets += 1
                return None
            return self._latency_s


# --- scheduled faults (command line) --------------------------------------------------------------------------
FAULT_KINDS = ("drop", "latency", "loss", "mode", "battery", "reject", "refuse_mode")


@dataclass(frozen=True)
class ScheduledFault:
    """A fault applied once the simulated time reaches at_s."""

    at_s: float
    kind: str  # one of FAULT_KINDS
    arg: str = ""  # kind-specific: duration (drop; empty = forever), seconds, fraction, mode name, command id

    def describe(self) -> str:
        return f"{self.kind}{'=' + self.arg if self.arg else ''} at t={self.at_s:g} s"


def parse_fault(text: str) -> ScheduledFault:
    """Parse 'AT_S:KIND[:ARG]', e.g. '30:drop:5', '10:mode:POSCTL', '60:battery:0.1', '20:reject:176',
    '0:refuse_mode:OFFBOARD'."""
    parts = text.split(":", 2)
    if len(parts) < 2:
        raise ConfigError(
            f"fault={text!r}: expected AT_S:KIND[:ARG] with KIND one of {', '.join(FAULT_KINDS)}"
        )
    at_text, kind = parts[0], parts[1].strip().lower()
    arg = parts[2].strip() if len(parts) > 2 else ""
    try:
        at_s = float(at_text)
    except ValueError:
        raise ConfigError(f"fault={text!r}: time {at_text!r} is not a number of seconds") from None
    if not (math.isfinite(at_s) and at_s >= 0):
        raise ConfigError(f"fault={text!r}: time {at_s} is out of range; allowed >= 0")
    if kind not in FAULT_KINDS:
        raise ConfigError(f"fault={text!r}: kind {kind!r} is unknown; allowed: {', '.join(FAULT_KINDS)}")
    if kind in ("latency", "loss", "battery") or (kind == "drop" and arg):
        try:
            value = float(arg)
        except ValueError:
            raise ConfigError(f"fault={text!r}: {kind} needs a number, got {arg!r}") from None
        ranges = {"latency": (0.0, 10.0), "loss": (0.0, 1.0), "battery": (0.0, 1.0), "drop": (0.0, math.inf)}
        lo, hi = ranges[kind]
        if not (lo <= value <= hi):
            raise ConfigError(f"fault={text!r}: {kind}={value} is out of range; allowed {lo}..{hi}")
    if kind in ("mode", "refuse_mode") and not arg:
        raise ConfigError(f"fault={text!r}: {kind} needs a mode name, e.g. 10:{kind}:POSCTL")
    if kind == "reject" and arg:
        try:
            int(arg)
        except ValueError:
            raise ConfigError(f"fault={text!r}: reject takes a MAV_CMD number, got {arg!r}") from None
    return ScheduledFault(at_s, kind, arg)
