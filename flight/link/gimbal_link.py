"""The link's gimbal channel: primary control of a gimbal manager, the pitch setpoint streamed with the velocity
setpoints, and its release on the safe stop. Backend-independent; a backend with gimbal support implements
`flight.link.backend.GimbalBackend` (pymavlink: flight/link/mavlink_link.py; MAVSDK: flight/link/mavsdk_gimbal.py). Owned by FlightLink, used under its lock.

Safe stop: no more gimbal setpoints, then MAV_CMD_DO_GIMBAL_MANAGER_CONFIGURE with -3 ("remove control if in
control"): the gimbal keeps its last angle and the pilot or a GCS can take it.
"""
from __future__ import annotations

import logging
import math
import threading
from collections.abc import Callable
from typing import Any

from flight.control.gimbal import GimbalCmd, GimbalInfo, clamp_pitch
from flight.control.types import FlightLinkError

log = logging.getLogger("flight.link.sender")


class GimbalChannel:
    """Gimbal control state of one link: whether we hold control, the latest setpoint, counters."""

    def __init__(self, backend: Any, clock: Callable[[], float], command_timeout_s: float) -> None:
        self._backend = backend
        self._clock = clock
        self._timeout_s = command_timeout_s
        self._lock = threading.Lock()
        self._cmd: GimbalCmd | None = None
        self._cmd_time_s = -math.inf
        self.controlled = False
        self._refused = False  # the manager refused control during this follow: fixed mount until the next
        self.sent = 0
        self.clamped = 0

    def info(self) -> GimbalInfo | None:
        info = getattr(self._backend, "gimbal_info", None)
        return info() if info is not None else None

    def command(self, cmd: GimbalCmd) -> bool:
        """Store a setpoint (clamped to the device's range), taking control first; False: not commandable."""
        info = self.info()
        if info is None or self._refused:
            return False
        if not self.controlled:
            try:
                self._backend.take_gimbal_control()
            except FlightLinkError as exc:
                log.warning("gimbal: could not take control (%s); fixed-mount behaviour", exc)
                self._refused = True
                return False
            log.info("gimbal: primary control taken (device %d)", info.device_id)
            self.controlled = True
        clamped, changed = clamp_pitch(cmd, info.pitch_min_deg, info.pitch_max_deg)
        with self._lock:
            self.clamped += int(changed)
            self._cmd, self._cmd_time_s = clamped, self._clock()
        return True

    def send_due(self, now_s: float) -> None:
        """Send the setpoint with a velocity setpoint while controlled and fresh (a stale one is not repeated)."""
        with self._lock:
            cmd = self._cmd if self.controlled and now_s - self._cmd_time_s <= self._timeout_s else None
        if cmd is None:
            return
        try:
            self._backend.send_gimbal_setpoint(cmd)
            self.sent += 1
        except Exception as exc:  # noqa: BLE001 - a failed gimbal send must not stop the velocity stream
            log.error("gimbal setpoint send failed: %s", exc)

    def release(self) -> None:
        """No more setpoints; release control (the gimbal holds its last angle). Never raises a link error."""
        with self._lock:
            controlled, self.controlled = self.controlled, False
            self._cmd, self._refused = None, False
        if controlled:
            try:
                self._backend.release_gimbal_control()
                log.info("gimbal: control released; it holds its last angle")
            except FlightLinkError as exc:
                log.warning("gimbal: releasing control failed: %s", exc)

    def stats(self) -> dict[str, Any]:
        return {"gimbal_setpoints_sent": self.sent, "gimbal_clamped": self.clamped,
                "gimbal_controlled": self.controlled}


__all__ = ["GimbalChannel"]
