"""Commands of the simulated autopilot: COMMAND_LONG / COMMAND_INT dispatch with COMMAND_ACK (arm, take-off,
land, return, mode changes, speed, reposition, message requests), SET_MODE, and the empty mission protocol.
Each command answers as the real PX4 or ArduCopter does, refusal texts included (as STATUSTEXT).
"""

from __future__ import annotations

import logging
import math
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field, replace

from pymavlink.dialects.v20 import ardupilotmega as mav

from flight.sim import control, telemetry
from flight.sim.battery import Battery
from flight.sim.config import SimConfig
from flight.sim.modes import Modes
from flight.sim.parameters import ParamProtocol
from flight.sim.personality import ARDUPILOT, GUIDED, OFFBOARD, PX4, px4_custom_mode
from flight.sim.state import Handler
from flight.sim.streams import Link, Streams, for_me

log = logging.getLogger(__name__)

# MAV_RESULT shorthands
ACCEPTED = mav.MAV_RESULT_ACCEPTED
TEMP_REJECTED = mav.MAV_RESULT_TEMPORARILY_REJECTED
DENIED = mav.MAV_RESULT_DENIED
UNSUPPORTED = mav.MAV_RESULT_UNSUPPORTED
FAILED = mav.MAV_RESULT_FAILED


@dataclass(eq=False)
class Commands(Handler):
    """Answers commands on the shared state; `received` keeps (sim_time_s, MAV_CMD, MAV_RESULT) of each."""

    config: SimConfig
    streams: Streams
    modes: Modes
    battery: Battery
    param_protocol: ParamProtocol
    snapshot: Callable[[], telemetry.Snapshot]  # what the vehicle reports now
    received: deque[tuple[float, int, int]] = field(default_factory=lambda: deque(maxlen=10_000))
    # injected faults: deny the next command (of this id, or any)
    reject_next: list[int | None] = field(default_factory=list)

    def handle_set_mode(self, link: Link, msg) -> None:
        """The SET_MODE message: ArduPilot acks it with its message id (11) as "command"; PX4 turns it into
        DO_SET_MODE and acks that."""
        result, text = self.modes.request_custom(msg.base_mode, msg.custom_mode)
        acked = mav.MAVLINK_MSG_ID_SET_MODE if self.p.name == ARDUPILOT else mav.MAV_CMD_DO_SET_MODE
        self.ack(link, msg, acked, result, text)

    def handle(self, link: Link, msg, is_int: bool) -> None:
        if not for_me(msg, self.config.system_id):
            return
        cmd = msg.command
        p = [msg.param1, msg.param2, msg.param3, msg.param4]
        if is_int:
            p += [msg.x, msg.y, msg.z]
        else:
            p += [msg.param5, msg.param6, msg.param7]
        for i, wanted in enumerate(self.reject_next):
            if wanted is None or wanted == cmd:
                self.reject_next.pop(i)
                log.info("fault: command %d rejected", cmd)
                self.ack(link, msg, cmd, DENIED)
                return
        handler = {
            mav.MAV_CMD_COMPONENT_ARM_DISARM: self.cmd_arm,
            mav.MAV_CMD_NAV_TAKEOFF: self.cmd_takeoff,
            mav.MAV_CMD_NAV_LAND: self.cmd_land,
            mav.MAV_CMD_NAV_RETURN_TO_LAUNCH: self.cmd_rtl,
            mav.MAV_CMD_DO_SET_MODE: self.cmd_set_mode,
            mav.MAV_CMD_SET_MESSAGE_INTERVAL: self.streams.cmd_set_interval,
            mav.MAV_CMD_GET_MESSAGE_INTERVAL: self.streams.cmd_get_interval,
            mav.MAV_CMD_REQUEST_MESSAGE: lambda lk, p: self.cmd_request_message(lk, p, msg),
            mav.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES: lambda lk, p: self.cmd_request_message(
                lk, [mav.MAVLINK_MSG_ID_AUTOPILOT_VERSION], msg
            ),
            mav.MAV_CMD_GET_HOME_POSITION: lambda lk, p: self.cmd_request_message(
                lk, [mav.MAVLINK_MSG_ID_HOME_POSITION], msg
            ),
            mav.MAV_CMD_NAV_LOITER_UNLIM: lambda lk, p: self.modes.request(self.p.mode(self.p.hold_mode)),
            mav.MAV_CMD_DO_SET_HOME: lambda lk, p: (DENIED, ""),
            mav.MAV_CMD_DO_CHANGE_SPEED: self.cmd_change_speed,
            mav.MAV_CMD_DO_REPOSITION: lambda lk, p: self.cmd_reposition(
                p, is_int, getattr(msg, "frame", 0)
            ),
        }.get(cmd)
        if handler is None:
            log.info("command %d unsupported", cmd)
            self.ack(link, msg, cmd, UNSUPPORTED)
            return
        try:
            outcome = handler(link, p)
        except (ValueError, OverflowError) as exc:  # e.g. NaN where the command needs an integer
            log.info("command %d with unusable parameters %s: %s", cmd, p, exc)
            self.ack(link, msg, cmd, DENIED)
            return
        if isinstance(outcome, tuple):
            result, text = outcome
        else:
            result, text = outcome, ""
        if result is None:  # the handler already answered (message requests answer after their ack)
            return
        self.ack(link, msg, cmd, result, text)

    def ack(self, link: Link, msg, command: int, result: int, text: str = "") -> None:
        self.received.append((self.state.sim_time_s, command, result))
        if text:
            self.streams.statustext(mav.MAV_SEVERITY_CRITICAL if result != ACCEPTED else mav.MAV_SEVERITY_INFO, text)
        link.encoder.send(
            mav.MAVLink_command_ack_message(
                command, result, 0, 0, msg.get_srcSystem(), msg.get_srcComponent()
            )
        )

    def cmd_arm(self, link: Link, p: list) -> tuple[int, str]:
        arm = p[0] >= 0.5
        force = abs(p[1] - 21196.0) < 0.5
        px4 = self.p.name == PX4
        if arm:
            if self.state.truth.armed:
                return ACCEPTED, ""
            if not force:
                if not self.state.mode.armable:
                    return FAILED, f"Arm: {self.state.mode.name} mode not armable"
                if self.state.mode.needs_position and not self.state.position_valid:
                    if px4:
                        return TEMP_REJECTED, "Arming denied: Resolve system health failures first"
                    return FAILED, "PreArm: Need Position Estimate"
                if px4 and self.state.mode.behaviour == OFFBOARD and not self.modes.offboard_signal_ok():
                    return TEMP_REJECTED, "Arming denied: offboard signal lost"
                if self.state.truth.battery_frac < self.battery.crit_threshold():
                    return (
                        (TEMP_REJECTED, "Arming denied: low battery")
                        if px4
                        else (FAILED, "PreArm: Battery 1 low voltage failsafe")
                    )
            self.state.truth = replace(self.state.truth, armed=True)
            self.state.airborne_since_arm = False
            self.state.ground_time_s = 0.0
            self.state.hold_point = None
            if self.p.name == ARDUPILOT and self.state.mode.behaviour == GUIDED:
                self.state.target = None
            self.streams.statustext(mav.MAV_SEVERITY_INFO, "Armed by external command" if px4 else "Arming motors")
            return ACCEPTED, ""
        if not self.state.truth.armed:
            return ACCEPTED, ""
        if self.state.truth.in_air and not force:
            return (DENIED, "Disarming denied: not landed") if px4 else (FAILED, "Disarm: vehicle is flying")
        self.modes.disarm("Disarmed by external command")
        return ACCEPTED, ""

    def cmd_takeoff(self, link: Link, p: list) -> tuple[int, str]:
        px4 = self.p.name == PX4
        if not self.state.truth.armed:
            return (TEMP_REJECTED, "Takeoff denied: disarmed") if px4 else (FAILED, "Takeoff: not armed")
        if not self.state.position_valid:
            return (
                (TEMP_REJECTED, "Takeoff denied: no global position")
                if px4
                else (FAILED, "Takeoff: need position")
            )
        if px4:
            min_alt = self.params.get("MIS_TAKEOFF_ALT")
            alt_rel = min_alt
            if math.isfinite(p[6]):
                alt_rel = p[6] - self.config.home_alt_m  # PX4 takes an AMSL altitude
            # the text names the altitude it climbs to (the commanded one, not MIS_TAKEOFF_ALT beside it)
            text = f"Takeoff to {alt_rel:.1f} meters above home"
            if alt_rel < min_alt:
                text = f"Using minimum takeoff altitude: {min_alt:.2f} m"
                alt_rel = min_alt
            self.modes.set_mode(self.p.mode("AUTO.TAKEOFF"))
            self.state.takeoff_down_m = -alt_rel  # above home, also when already flying
            self.state.takeoff_started_s = self.state.sim_time_s
            return ACCEPTED, text
        if self.state.mode.behaviour != GUIDED:
            return FAILED, "Takeoff: mode must be GUIDED"
        if self.state.truth.in_air:
            return FAILED, "Takeoff: already flying"
        alt_rel = p[6] if math.isfinite(p[6]) and p[6] > 0 else 1.0
        self.state.takeoff_down_m = -alt_rel
        self.state.takeoff_started_s = self.state.sim_time_s
        self.state.target = None
        self.state.hold_point = (self.state.truth.north_m, self.state.truth.east_m, -alt_rel)
        return ACCEPTED, ""

    def cmd_change_speed(self, link: Link, p: list) -> tuple[int, str]:
        speed = p[1]
        if not math.isfinite(speed) or speed < 0:
            return ACCEPTED, ""  # -1: no change
        if self.p.name == PX4:
            self.params.set("MPC_XY_CRUISE", min(speed, self.params.get("MPC_XY_VEL_MAX")))
        else:
            self.params.set("WPNAV_SPEED", speed * 100.0)
        return ACCEPTED, ""

    def cmd_reposition(self, p: list, is_int: bool, frame: int) -> tuple[int, str]:
        """Fly to a global point and hold there (PX4: in AUTO.LOITER; ArduPilot: a GUIDED position target)."""
        t = self.state.truth
        if not (t.armed and t.in_air and self.state.position_valid):
            return (TEMP_REJECTED if self.p.name == PX4 else FAILED), "Reposition: not flying"
        lat = p[4] * 1e-7 if is_int else p[4]
        lon = p[5] * 1e-7 if is_int else p[5]
        if is_int and (p[4] == 0 and p[5] == 0):
            lat = lon = math.nan
        north, east = t.north_m, t.east_m
        if math.isfinite(lat) and math.isfinite(lon):
            north, east = telemetry.lat_lon_to_ne(
                lat, lon, self.config.home_lat_deg, self.config.home_lon_deg
            )
        down = t.down_m
        if math.isfinite(p[6]):
            relative = frame in (mav.MAV_FRAME_GLOBAL_RELATIVE_ALT, mav.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT)
            down = -(p[6] if relative else p[6] - self.config.home_alt_m)
        point = (north, east, min(down, -0.5))
        if self.p.name == PX4:
            self.modes.set_mode(self.p.mode("AUTO.LOITER"))
            self.state.hold_point = point
            return ACCEPTED, ""
        if self.state.mode.behaviour != GUIDED:
            if not int(p[1]) & mav.MAV_DO_REPOSITION_FLAGS_CHANGE_MODE:
                return FAILED, "Reposition: mode must be GUIDED"
            self.modes.set_mode(self.p.mode("GUIDED"))
        self.state.target = control.Target(point, (None, None, None), None, None, self.state.sim_time_s)
        self.state.takeoff_down_m = None
        self.state.guided_timed_out = False
        return ACCEPTED, ""

    def cmd_land(self, link: Link, p: list) -> int | tuple[int, str]:
        spec = self.p.mode("AUTO.LAND" if self.p.name == PX4 else "LAND")
        return self.modes.request(spec)

    def cmd_rtl(self, link: Link, p: list) -> int | tuple[int, str]:
        spec = self.p.mode("AUTO.RTL" if self.p.name == PX4 else "RTL")
        return self.modes.request(spec)

    def cmd_set_mode(self, link: Link, p: list) -> int | tuple[int, str]:
        if self.p.name == PX4:
            main, sub = int(p[1]), int(p[2])
            if main == 4 and sub == 0:
                sub = 3  # AUTO with no sub mode: PX4 goes to LOITER
            custom = px4_custom_mode(main, sub)
        else:
            custom = int(p[1])
        return self.modes.request_custom(int(p[0]), custom)

    def cmd_request_message(self, link: Link, p: list, msg) -> None:
        msg_id = int(p[0])
        cmd = msg.command
        if msg_id == mav.MAVLINK_MSG_ID_AUTOPILOT_VERSION:
            self.ack(link, msg, cmd, ACCEPTED)
            link.encoder.send(self.autopilot_version())
            return
        if msg_id == mav.MAVLINK_MSG_ID_PARAM_VALUE:
            entry = self.params.entry_at(int(p[1]))
            self.ack(link, msg, cmd, ACCEPTED if entry else FAILED)
            if entry:
                self.param_protocol.send(link, entry)
            return
        builder = telemetry.BUILDERS.get(msg_id)
        if builder is None or not self.streams.producible(msg_id):
            self.ack(link, msg, cmd, UNSUPPORTED if self.p.name == PX4 else FAILED)
            return
        out = builder(self.snapshot())
        if out is None:  # e.g. HOME_POSITION before home is set
            self.ack(link, msg, cmd, FAILED)
            return
        self.ack(link, msg, cmd, ACCEPTED)
        link.encoder.send(out)
        return

    def autopilot_version(self):
        uid = 0x53494D0000000000 | (self.config.system_id << 8) | (1 if self.p.name == PX4 else 3)
        return mav.MAVLink_autopilot_version_message(
            self.p.capabilities,
            self.p.flight_sw_version,
            0,
            0,
            0x00010000,
            [0] * 8,
            [0] * 8,
            [0] * 8,
            0x1209 if self.p.name == ARDUPILOT else 0x26AC,
            0x5741 if self.p.name == ARDUPILOT else 0x0011,
            uid,
        )

    def handle_mission(self, link: Link, msg) -> None:
        # No mission storage: the vehicle reports an empty plan (so a GCS finishes its download) and refuses uploads.
        mission_type = getattr(msg, "mission_type", 0)
        src = (msg.get_srcSystem(), msg.get_srcComponent())
        if msg.get_type() == "MISSION_REQUEST_LIST":
            link.encoder.send(mav.MAVLink_mission_count_message(*src, 0, mission_type))
        elif msg.get_type() == "MISSION_COUNT":
            result = mav.MAV_MISSION_ACCEPTED if msg.count == 0 else mav.MAV_MISSION_UNSUPPORTED
            link.encoder.send(mav.MAVLink_mission_ack_message(*src, result, mission_type))
        else:
            link.encoder.send(mav.MAVLink_mission_ack_message(*src, mav.MAV_MISSION_ACCEPTED, mission_type))


__all__ = ["Commands"]
