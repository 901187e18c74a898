"""The gimbal (MAVLink gimbal protocol v2) through MAVSDK's Gimbal plugin: the MavsdkBackend's half of
`flight.link.gimbal_link.GimbalChannel`, with the same semantics as the pymavlink backend's.
More in docs/module_notes.md (flight.link.mavsdk_gimbal).
"""
from __future__ import annotations

import json
import logging
import math
import threading
from collections.abc import Callable
from typing import Any

from mavsdk.plugins.gimbal import ControlMode, Gimbal, GimbalError, GimbalMode, SendMode
from mavsdk.plugins.mavlink_direct import MavlinkDirect

from flight.control.gimbal import GIMBAL_LOST_S, GimbalCmd, GimbalInfo
from flight.control.types import CommandRejected, FlightLinkError, LinkTimeout

log = logging.getLogger("flight.link.sender")

_NO_ANSWER = {"TIMEOUT", "NO_SYSTEM"}


class MavsdkGimbal:
    """One system's gimbal through MAVSDK. Callbacks run on MAVSDK's thread; the commands are blocking calls."""

    def __init__(self, system: Any, direct: MavlinkDirect, target_system: int, update: Callable[..., None],
                 clock: Callable[[], float]) -> None:
        self._target_system = target_system
        self._update = update  # the backend's state update (also the sink's)
        self._clock = clock
        self._lock = threading.Lock()
        self._ranges: dict[tuple[str, int], tuple[float, float, int]] = {}  # (message, compid) -> pitch lo, hi, caps
        self._item: Any = None  # MAVSDK's GimbalItem of the gimbal we use (the first listed)
        self._info: GimbalInfo | None = None
        self._last_s = -math.inf
        # the range messages first: they answer MAVSDK's own requests, which the plugin sends once it exists
        for name in ("GIMBAL_MANAGER_INFORMATION", "GIMBAL_DEVICE_INFORMATION"):
            direct.subscribe_message(name, self._on_information)
        self._plugin = Gimbal(system)
        self._plugin.subscribe_gimbal_list(self._on_list)
        self._plugin.subscribe_attitude(self._on_attitude)

    # -- callbacks (MAVSDK's thread) -----------------------------------------------------------------------
    def _on_information(self, message: Any, _ud: Any) -> None:
        if message.system_id != self._target_system:
            return
        try:
            fields = json.loads(message.fields_json)
            lo, hi = math.degrees(float(fields["pitch_min"])), math.degrees(float(fields["pitch_max"]))
            caps = int(fields.get("cap_flags", 0))
        except (ValueError, KeyError, TypeError) as exc:
            log.debug("unreadable %s: %s", message.message_name, exc)
            return
        with self._lock:
            self._ranges[(message.message_name, int(message.component_id))] = (lo, hi, caps)
        self._resolve()

    def _on_list(self, gimbal_list: Any, _ud: Any) -> None:
        with self._lock:
            if self._item is None and gimbal_list.gimbals:
                self._item = gimbal_list.gimbals[0]
        self._resolve()

    def _resolve(self) -> None:
        """The GimbalInfo, once MAVSDK listed the gimbal and its pitch range is known."""
        with self._lock:
            item = self._item
            if self._info is not None or item is None:
                return
            device_compid = item.gimbal_device_id if item.gimbal_device_id > 6 else item.gimbal_manager_component_id
            found = (self._ranges.get(("GIMBAL_MANAGER_INFORMATION", item.gimbal_manager_component_id))
                     or self._ranges.get(("GIMBAL_DEVICE_INFORMATION", device_compid)))
            if found is None:
                return
            lo, hi, caps = found
            self._info = GimbalInfo(manager_compid=int(item.gimbal_manager_component_id),
                                    device_id=int(item.gimbal_device_id), pitch_min_deg=lo, pitch_max_deg=hi,
                                    cap_flags=caps)
        log.info("gimbal manager found (MAVSDK gimbal %d): component %d, device %d, pitch %.0f..%.0f deg",
                 item.gimbal_id, self._info.manager_compid, self._info.device_id, lo, hi)

    def _on_attitude(self, attitude: Any, _ud: Any) -> None:
        item = self._item
        if item is None or attitude.gimbal_id != item.gimbal_id:
            return
        e = attitude.euler_angle_forward
        pitch, yaw = float(e.pitch_deg), float(e.yaw_deg)
        if not math.isfinite(pitch):
            return
        now = self._clock()
        if not math.isfinite(self._last_s) or now - self._last_s > GIMBAL_LOST_S:
            log.info("gimbal attitude reported: pitch %.1f deg", pitch)
        self._last_s = now
        yaw = (yaw + 540.0) % 360.0 - 180.0 if math.isfinite(yaw) else math.nan
        self._update(gimbal_pitch_deg=pitch, gimbal_yaw_deg=yaw)

    def check(self) -> None:
        """Called with every telemetry update: a gimbal silent for GIMBAL_LOST_S is gone (the fixed mount applies)."""
        if math.isfinite(self._last_s) and self._clock() - self._last_s > GIMBAL_LOST_S:
            self._last_s = -math.inf
            log.warning("gimbal lost: no GIMBAL_DEVICE_ATTITUDE_STATUS for %.1f s; fixed-mount camera from now on",
                        GIMBAL_LOST_S)
            self._update(gimbal_pitch_deg=math.nan, gimbal_yaw_deg=math.nan)

    # -- flight.link.backend gimbal seam (the link's threads) ---------------------------------------------------
    def info(self) -> GimbalInfo | None:
        return self._info

    def _gimbal_id(self, what: str) -> int:
        if self._info is None or self._item is None:
            raise FlightLinkError(f"{what}: no gimbal manager found")
        return int(self._item.gimbal_id)

    def _call(self, what: str, fn: Callable[..., Any], *args: Any) -> None:
        try:
            fn(self._gimbal_id(what), *args)
        except GimbalError as exc:
            result = getattr(exc.result, "name", str(exc.result))
            if result in _NO_ANSWER:
                raise LinkTimeout(f"{what}: no answer from the gimbal manager ({result})") from exc
            raise CommandRejected(what, result) from exc

    def take_control(self) -> None:
        self._call("gimbal: take control", self._plugin.take_control, ControlMode.PRIMARY)

    def release_control(self) -> None:
        if self._info is not None:
            self._call("gimbal: release control", self._plugin.release_control)

    def send_setpoint(self, cmd: GimbalCmd) -> None:
        self._call("gimbal: setpoint", self._plugin.set_angles, 0.0, float(cmd.pitch_deg), float(cmd.yaw_deg),
                   GimbalMode.YAW_FOLLOW, SendMode.STREAM)


__all__ = ["MavsdkGimbal"]
