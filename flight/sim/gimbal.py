"""The simulated autopilot's gimbal (MAVLink gimbal protocol v2), with each autopilot's own message flow.
More in docs/module_notes.md (flight.sim.gimbal).
"""

from __future__ import annotations

import logging
import math
from collections.abc import Callable
from dataclasses import dataclass, field

from pymavlink.dialects.v20 import ardupilotmega as mav

from flight.control.gimbal import (
    FLAG_PITCH_LOCK,
    FLAG_ROLL_LOCK,
    FLAG_YAW_IN_VEHICLE_FRAME,
    pitch_yaw_from_quaternion,
    quaternion_from_pitch_yaw,
)
from flight.sim.personality import PX4
from flight.sim.state import Handler
from flight.sim.streams import Link, Streams, for_me

log = logging.getLogger(__name__)

ATTITUDE_INTERVAL_S = 0.1
STATUS_INTERVAL_S = 0.2
HEARTBEAT_INTERVAL_S = 1.0
RESPONSE_TAU_S = 0.12  # first-order lag of the device
MAX_SLEW_DEG_S = 120.0  # the motors' slew-rate limit
NEUTRAL_PITCH_DEG = -30.0  # where the device points at boot and while nobody commands it
PX4_DEVICE_PITCH_DEG = (-90.0, 30.0)  # the simulated MAVLink device's range (PX4 takes it from the device)
_YAW_RANGE_DEG = (-180.0, 180.0)
_CAPS = (mav.GIMBAL_MANAGER_CAP_FLAGS_HAS_PITCH_AXIS | mav.GIMBAL_MANAGER_CAP_FLAGS_HAS_PITCH_LOCK
         | mav.GIMBAL_MANAGER_CAP_FLAGS_HAS_YAW_AXIS | mav.GIMBAL_MANAGER_CAP_FLAGS_HAS_YAW_FOLLOW)

_DEVICE_CAPS = (mav.GIMBAL_DEVICE_CAP_FLAGS_HAS_PITCH_AXIS | mav.GIMBAL_DEVICE_CAP_FLAGS_HAS_PITCH_LOCK
                | mav.GIMBAL_DEVICE_CAP_FLAGS_HAS_YAW_AXIS | mav.GIMBAL_DEVICE_CAP_FLAGS_HAS_YAW_FOLLOW)


@dataclass(frozen=True)
class GimbalSetpoint:
    """One pitch/yaw setpoint the manager accepted (degrees; NaN where a rate was given instead)."""

    sim_time_s: float
    pitch_deg: float
    yaw_deg: float
    pitch_rate_deg_s: float
    yaw_rate_deg_s: float
    source: tuple[int, int]  # (sysid, compid)


@dataclass(eq=False)
class SimGimbal(Handler):
    """The gimbal manager and device of the simulated autopilot."""

    streams: Streams
    ack: Callable[..., None]  # Commands.ack(link, msg, command, result, text="")
    system_id: int = 1
    pitch_deg: float = NEUTRAL_PITCH_DEG  # the device's attitude: pitch from the horizon (up positive)
    yaw_deg: float = 0.0  # and yaw from the heading
    target_pitch_deg: float = NEUTRAL_PITCH_DEG
    target_yaw_deg: float = 0.0
    rate_pitch_deg_s: float = math.nan  # rate mode while finite
    rate_yaw_deg_s: float = math.nan
    primary: tuple[int, int] = (0, 0)
    setpoints: list[GimbalSetpoint] = field(default_factory=list)
    ignored: int = 0  # setpoints from a component without control
    _next_s: dict[str, float] = field(default_factory=dict)
    _device_encoders: dict[str, mav.MAVLink] = field(default_factory=dict)

    # --- what the personality makes of it -------------------------------------------------------------
    @property
    def present(self) -> bool:
        if self.p.name == PX4:
            return self.params.get("MNT_MODE_IN") == 4 and self.params.get("MNT_MODE_OUT") == 2
        return self.params.get("MNT1_TYPE") != 0

    @property
    def device_id(self) -> int:
        return mav.MAV_COMP_ID_GIMBAL if self.p.name == PX4 else 1

    def pitch_range_deg(self) -> tuple[float, float]:
        if self.p.name == PX4:
            return PX4_DEVICE_PITCH_DEG
        return self.params.get("MNT1_PITCH_MIN"), self.params.get("MNT1_PITCH_MAX")

    # --- messages -------------------------------------------------------------------------------------
    def _to_device(self, msg) -> bool:
        """PX4's device answers as its own component (154); ArduPilot's is the autopilot."""
        return (self.p.name == PX4 and getattr(msg, "target_system", 0) in (0, self.system_id)
                and getattr(msg, "target_component", 0) in (0, mav.MAV_COMP_ID_GIMBAL))

    def handle_command(self, link: Link, msg) -> bool:
        """Answer a gimbal manager command; False when it is not one (or there is no gimbal): not handled."""
        if not self.present:
            return False
        cmd = msg.command
        p1 = msg.param1
        src = (msg.get_srcSystem(), msg.get_srcComponent())
        device_info = cmd == mav.MAV_CMD_REQUEST_MESSAGE and int(p1) == mav.MAVLINK_MSG_ID_GIMBAL_DEVICE_INFORMATION
        if device_info and self._to_device(msg):
            ack = mav.MAVLink_command_ack_message(cmd, mav.MAV_RESULT_ACCEPTED, 0, 0, src[0], src[1])
            self._from_device(ack, link)
            self._from_device(self.device_information(), link)
            return True
        if not for_me(msg, self.system_id):
            return False
        if device_info and self.p.name != PX4:
            self.ack(link, msg, cmd, mav.MAV_RESULT_ACCEPTED)
            link.encoder.send(self.device_information())
            return True
        if cmd == mav.MAV_CMD_REQUEST_MESSAGE and int(p1) in (mav.MAVLINK_MSG_ID_GIMBAL_MANAGER_INFORMATION,
                                                               mav.MAVLINK_MSG_ID_GIMBAL_MANAGER_STATUS):
            self.ack(link, msg, cmd, mav.MAV_RESULT_ACCEPTED)
            info = int(p1) == mav.MAVLINK_MSG_ID_GIMBAL_MANAGER_INFORMATION
            link.encoder.send(self.information() if info else self.status())
            return True
        if cmd == mav.MAV_CMD_DO_GIMBAL_MANAGER_CONFIGURE:
            self.ack(link, msg, cmd, self.configure(int(p1), int(msg.param2), src))
            self.streams.broadcast(self.status())
            return True
        if cmd == mav.MAV_CMD_DO_GIMBAL_MANAGER_PITCHYAW:
            if not self._may_command(src):
                self.ignored += 1
                self.ack(link, msg, cmd, mav.MAV_RESULT_DENIED)
                return True
            self._set(msg.param1, msg.param2, msg.param3, msg.param4, src)
            self.ack(link, msg, cmd, mav.MAV_RESULT_ACCEPTED)
            return True
        return False

    def _setpoint_source(self, msg) -> tuple[int, int] | None:
        """The sender of a manager setpoint message it may act on (None: not for us, or not in control)."""
        if not self.present or not for_me(msg, self.system_id) or msg.gimbal_device_id not in (0, self.device_id):
            return None
        src = (msg.get_srcSystem(), msg.get_srcComponent())
        if not self._may_command(src):
            self.ignored += 1
            return None
        return src

    def handle_set_pitchyaw(self, msg) -> None:
        """GIMBAL_MANAGER_SET_PITCHYAW (radians); no answer, as on the real managers."""
        src = self._setpoint_source(msg)
        if src is None:
            return
        self._set(math.degrees(msg.pitch), math.degrees(msg.yaw), math.degrees(msg.pitch_rate),
                  math.degrees(msg.yaw_rate), src)

    def handle_set_attitude(self, msg) -> None:
        """GIMBAL_MANAGER_SET_ATTITUDE (quaternion, or NaN and rates in rad/s); no answer, as on the real managers."""
        src = self._setpoint_source(msg)
        if src is None:
            return
        if all(math.isfinite(v) for v in msg.q):
            pitch, yaw = pitch_yaw_from_quaternion(msg.q)
            self._set(pitch, yaw, math.nan, math.nan, src)
        else:
            self._set(math.nan, math.nan, math.degrees(msg.angular_velocity_y), math.degrees(msg.angular_velocity_z),
                      src)

    def configure(self, sysid: int, compid: int, src: tuple[int, int]) -> int:
        if sysid == -1:
            return mav.MAV_RESULT_ACCEPTED
        if sysid == -2:
            self.primary = src
        elif sysid == -3:
            if self.primary == src:
                self.primary = (0, 0)
        elif sysid == 0:
            self.primary = (0, 0)
        elif sysid > 0:
            self.primary = (sysid, max(0, compid))
        else:
            return mav.MAV_RESULT_DENIED
        log.info("gimbal: primary control %s", self.primary)
        return mav.MAV_RESULT_ACCEPTED

    def _may_command(self, src: tuple[int, int]) -> bool:
        return self.primary == (0, 0) or self.primary == src

    def _set(self, pitch: float, yaw: float, pitch_rate: float, yaw_rate: float, src: tuple[int, int]) -> None:
        lo, hi = self.pitch_range_deg()
        self.setpoints.append(GimbalSetpoint(self.state.sim_time_s, pitch, yaw, pitch_rate, yaw_rate, src))
        if math.isfinite(pitch):
            self.target_pitch_deg, self.rate_pitch_deg_s = min(hi, max(lo, pitch)), math.nan
        elif math.isfinite(pitch_rate):
            self.rate_pitch_deg_s = pitch_rate
        if math.isfinite(yaw):
            self.target_yaw_deg, self.rate_yaw_deg_s = max(-180.0, min(180.0, yaw)), math.nan
        elif math.isfinite(yaw_rate):
            self.rate_yaw_deg_s = yaw_rate

    # --- physics and streams --------------------------------------------------------------------------
    def step(self, dt_s: float) -> None:
        if not self.present:
            return
        lo, hi = self.pitch_range_deg()
        if math.isfinite(self.rate_pitch_deg_s):
            self.target_pitch_deg = min(hi, max(lo, self.target_pitch_deg + self.rate_pitch_deg_s * dt_s))
        if math.isfinite(self.rate_yaw_deg_s):
            self.target_yaw_deg = max(-180.0, min(180.0, self.target_yaw_deg + self.rate_yaw_deg_s * dt_s))
        alpha = min(1.0, dt_s / RESPONSE_TAU_S)
        limit = MAX_SLEW_DEG_S * dt_s
        for name, target in (("pitch_deg", self.target_pitch_deg), ("yaw_deg", self.target_yaw_deg)):
            now = getattr(self, name)
            setattr(self, name, now + max(-limit, min(limit, alpha * (target - now))))

    def _due(self, key: str, now_s: float, interval_s: float) -> bool:
        if now_s + 1e-9 < self._next_s.get(key, 0.0):
            return False
        self._next_s[key] = now_s + interval_s
        return True

    def send_due(self, now_s: float) -> None:
        if not self.present:
            return
        if self._due("attitude", now_s, ATTITUDE_INTERVAL_S):
            self._from_device(self.attitude_status())
        if self._due("status", now_s, STATUS_INTERVAL_S):
            self.streams.broadcast(self.status())
        if self.p.name == PX4 and self._due("heartbeat", now_s, HEARTBEAT_INTERVAL_S):
            self._from_device(mav.MAVLink_heartbeat_message(mav.MAV_TYPE_GIMBAL, mav.MAV_AUTOPILOT_INVALID, 0, 0,
                                                             mav.MAV_STATE_ACTIVE, 3))

    def _from_device(self, msg, only: Link | None = None) -> None:
        """PX4: the device is its own component (154), with its own sequence numbers; ArduPilot: the autopilot."""
        if self.p.name != PX4:
            self.streams.broadcast(msg)
            return
        for key, link in list(self.streams.links.items()):
            if only is not None and link is not only:
                continue
            enc = self._device_encoders.get(key)
            if enc is None or enc.file is not link:
                enc = mav.MAVLink(link, srcSystem=link.encoder.srcSystem, srcComponent=mav.MAV_COMP_ID_GIMBAL)
                self._device_encoders[key] = enc
            enc.send(msg)

    def _boot_ms(self) -> int:
        return int(self.state.sim_time_s * 1000) & 0xFFFFFFFF

    def information(self):
        lo, hi = self.pitch_range_deg()
        return mav.MAVLink_gimbal_manager_information_message(
            self._boot_ms(), _CAPS, self.device_id, 0.0, 0.0, math.radians(lo), math.radians(hi),
            math.radians(_YAW_RANGE_DEG[0]), math.radians(_YAW_RANGE_DEG[1]))

    def device_information(self):
        lo, hi = self.pitch_range_deg()
        device_id = 0 if self.p.name == PX4 else self.device_id  # 0: the sender is the device
        return mav.MAVLink_gimbal_device_information_message(
            self._boot_ms(), b"followme", b"sim gimbal", b"", 0, 0, 0, _DEVICE_CAPS, 0, 0.0, 0.0, math.radians(lo),
            math.radians(hi), math.radians(_YAW_RANGE_DEG[0]), math.radians(_YAW_RANGE_DEG[1]), device_id)

    def status(self):
        flags = FLAG_ROLL_LOCK | FLAG_PITCH_LOCK | FLAG_YAW_IN_VEHICLE_FRAME
        return mav.MAVLink_gimbal_manager_status_message(self._boot_ms(), flags, self.device_id, self.primary[0],
                                                         self.primary[1], 0, 0)

    def attitude_status(self):
        flags = FLAG_ROLL_LOCK | FLAG_PITCH_LOCK | FLAG_YAW_IN_VEHICLE_FRAME
        q = quaternion_from_pitch_yaw(self.pitch_deg, self.yaw_deg)
        device_id = 0 if self.p.name == PX4 else self.device_id  # 0: the sender (154) is the device
        return mav.MAVLink_gimbal_device_attitude_status_message(
            0, 0, self._boot_ms(), flags, q, math.nan, math.nan, math.nan, 0, math.radians(self.yaw_deg), math.nan,
            device_id)


__all__ = ["GimbalSetpoint", "SimGimbal"]
