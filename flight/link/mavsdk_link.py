"""MAVSDK backend of the flight link (mavsdk 4.x, the native ctypes binding): PX4 offboard velocity control.

With flight/link/mavsdk_gimbal.py (its gimbal half), the only module that imports mavsdk. Uses the synchronous API
(blocking calls, callbacks on MAVSDK's thread); the FlightLink's sender calls `set_velocity_body` at its own rate, so MAVSDK's 20 Hz re-send only ever repeats
what our sender last set (zero after the command timeout), and it is switched off when we stop streaming.
"""
from __future__ import annotations

import json
import logging
import math
import threading
import time
from typing import Any

import mavsdk
from mavsdk.plugins.action import Action, ActionError, ActionResult
from mavsdk.plugins.mavlink_direct import MavlinkDirect, MavlinkDirectError, MavlinkMessage
from mavsdk.plugins.offboard import Offboard, OffboardError, OffboardResult, VelocityBodyYawspeed
from mavsdk.plugins.telemetry import Telemetry, TelemetryError

from flight.control.gimbal import GimbalCmd, GimbalInfo
from flight.control.types import (
    CommandRejected,
    ConfigError,
    FlightLinkError,
    FlightMode,
    LinkTimeout,
    VelocityBodyCmd,
)
from flight.link.backend import PROGRESS_EVERY_S, ConnectProgress, StateAssembler, TelemetrySink
from flight.link.config import LinkConfig
from flight.link.endpoint import Endpoint
from flight.link.mavsdk_gimbal import MavsdkGimbal
from flight.link.modes import decode_mode

log = logging.getLogger(__name__)

_HEARTBEAT_ID = 0
_EKF_STATUS_REPORT_ID = 193
_EKF_POS_HORIZ_ABS = 16  # EKF_STATUS_FLAGS
_EKF_CONST_POS_MODE = 128
_AUTOPILOTS = {"px4": mavsdk.Autopilot.PX4, "ardupilot": mavsdk.Autopilot.ARDUPILOT}
# Results that mean "no answer" rather than "refused"
_NO_ANSWER = {"TIMEOUT", "NO_SYSTEM", "CONNECTION_ERROR"}
# ArduPilot streams nothing until asked (MAVSDK's set_rate_* sends MAV_CMD_SET_MESSAGE_INTERVAL)
_ARDUPILOT_RATES = (
    ("set_rate_position", "GLOBAL_POSITION_INT"),
    ("set_rate_position_velocity_ned", "LOCAL_POSITION_NED"),
    ("set_rate_attitude_euler", "ATTITUDE"),
    ("set_rate_velocity_ned", "GLOBAL_POSITION_INT"),
    ("set_rate_gps_info", "GPS_RAW_INT"),
    ("set_rate_battery", "SYS_STATUS"),
    ("set_rate_home", "HOME_POSITION"),
    ("set_rate_in_air", "EXTENDED_SYS_STATE"),
)


_LOGS_ROUTED = False
_MAVSDK_LOG = logging.getLogger("mavsdk")


def _route_mavsdk_logs() -> None:
    """Send MAVSDK's own log lines to Python logging (once per process) instead of its coloured stdout."""
    global _LOGS_ROUTED
    if _LOGS_ROUTED:
        return
    levels = {mavsdk.LogLevel.DEBUG: logging.DEBUG, mavsdk.LogLevel.INFO: logging.INFO,
              mavsdk.LogLevel.WARN: logging.WARNING, mavsdk.LogLevel.ERROR: logging.ERROR}

    def handler(level: Any, message: str, file: str | None, line: int) -> bool:
        _MAVSDK_LOG.log(levels.get(level, logging.INFO), "%s (%s:%d)", message, file or "?", line)
        return True

    mavsdk.log_subscribe(handler)
    _LOGS_ROUTED = True


def _raise_for(what: str, exc: ActionError | OffboardError) -> None:
    result = getattr(exc.result, "name", str(exc.result))
    if result in _NO_ANSWER:
        raise LinkTimeout(f"{what}: no answer from the vehicle ({result})") from exc
    raise CommandRejected(what, result) from exc


class MavsdkBackend:
    """LinkBackend over MAVSDK (see flight.link.backend.LinkBackend)."""

    name = "mavsdk"

    def __init__(self, endpoint: Endpoint, autopilot: str, config: LinkConfig, clock: Any = time.monotonic) -> None:
        self.autopilot = autopilot
        # MAVSDK reports ArduCopter GUIDED as OFFBOARD; our heartbeat decoding keeps the autopilot's own name.
        self.follow_mode = FlightMode.OFFBOARD if autopilot == "px4" else FlightMode.GUIDED
        self._endpoint = endpoint
        self._config = config
        self._clock = clock
        self._state = StateAssembler(clock)
        self._sink: TelemetrySink | None = None
        self._mavsdk: Any = None
        self._system: Any = None
        self._telemetry: Any = None
        self._action: Any = None
        self._direct: Any = None
        self._gimbal: MavsdkGimbal | None = None
        self._offboard: Any = None
        self._offboard_lock = threading.Lock()
        self._heartbeat_seen = False
        self._health: Any = None
        self._target_system = 0
        self._ekf_flags: int | None = None
        self._ekf_gps_text = False
        self._last_global_position_s = -math.inf
        self._closed = False

    # -- connection ----------------------------------------------------------------------------------------
    def open(self, sink: TelemetrySink, timeout_s: float) -> None:
        self._sink = sink
        url = self._endpoint.mavsdk_url()
        _route_mavsdk_logs()
        configuration = mavsdk.Configuration.create_manual(self._config.sysid, self._config.compid, True)
        self._mavsdk = mavsdk.Mavsdk(configuration)
        result = self._mavsdk.add_any_connection(url)
        if result != mavsdk.ConnectionResult.SUCCESS:
            raise LinkTimeout(f"could not open {url} with MAVSDK: {result.name}")
        # waited for in slices, so that a long wait says what it waits for
        progress = ConnectProgress(f"HEARTBEAT from the {self.autopilot} autopilot at {url}", timeout_s,
                                   "check that the vehicle / SITL runs and sends to this port (link.url)",
                                   every_s=0.0)
        deadline = time.monotonic() + timeout_s
        system = None
        while system is None:
            remaining = deadline - time.monotonic()
            if remaining <= 0:
                break
            system = self._mavsdk.first_autopilot(min(remaining, PROGRESS_EVERY_S))
            if system is None and time.monotonic() < deadline:
                progress.tick()
        if system is None:
            raise LinkTimeout(
                f"no HEARTBEAT from an autopilot at {url} within {timeout_s:.1f} s "
                f"(is the vehicle running and the URL right?)"
            )
        self._system = system
        self._target_system = system.get_system_id()
        reported = system.autopilot_type()
        if reported not in (_AUTOPILOTS[self.autopilot], mavsdk.Autopilot.UNKNOWN):
            raise ConfigError(
                f"link.autopilot={self.autopilot!r} but the vehicle at {url} reports {reported.name}; "
                f"allowed here: the autopilot the vehicle runs"
            )
        self._telemetry = Telemetry(system)
        self._action = Action(system)
        self._direct = MavlinkDirect(system)
        self._direct.subscribe_message("HEARTBEAT", self._on_heartbeat)
        self._gimbal = MavsdkGimbal(system, self._direct, self._target_system, self._update, self._clock)
        self._subscribe_telemetry()
        if self._config.heartbeat_rate_hz > 0:  # the mode (pilot takeover) is only in HEARTBEAT, 1 Hz by default
            self._set_message_interval(_HEARTBEAT_ID, self._config.heartbeat_rate_hz)
        if self.autopilot == "ardupilot":
            # MAVSDK's health flags stay false on ArduPilot: read the EKF report and STATUSTEXT ourselves.
            self._direct.subscribe_message("EKF_STATUS_REPORT", self._on_ekf_status)
            self._telemetry.subscribe_status_text(self._on_status_text)
            self._request_ardupilot_rates()

    # -- gimbal (flight.link.mavsdk_gimbal; the seam flight.link.gimbal_link.GimbalChannel uses) ----------------------
    def gimbal_info(self) -> GimbalInfo | None:
        return self._gimbal.info() if self._gimbal is not None else None

    def take_gimbal_control(self) -> None:
        """MAVSDK take_control(PRIMARY); CommandRejected on refusal, LinkTimeout without an answer."""
        self._gimbal_or_raise("take_gimbal_control").take_control()

    def release_gimbal_control(self) -> None:
        """MAVSDK release_control (CONFIGURE -3): the gimbal stays at its last angle."""
        if self._gimbal is not None:
            self._gimbal.release_control()

    def send_gimbal_setpoint(self, cmd: GimbalCmd) -> None:
        """GIMBAL_MANAGER_SET_ATTITUDE through MAVSDK: pitch from the horizon, yaw in the vehicle frame."""
        self._gimbal_or_raise("send_gimbal_setpoint").send_setpoint(cmd)

    def _gimbal_or_raise(self, what: str) -> MavsdkGimbal:
        if self._gimbal is None:
            raise FlightLinkError(f"{what}: MAVSDK link is not open")
        return self._gimbal

    def read_params(self, names: list[str], timeout_s: float) -> dict[str, float | None]:
        """MAVSDK's Param plugin: float first, then integer; None where the autopilot has no such parameter."""
        from mavsdk.plugins.param import Param, ParamError

        param = Param(self._system)
        out: dict[str, float | None] = {}
        deadline = time.monotonic() + timeout_s
        for name in dict.fromkeys(names):
            out[name] = None
            if time.monotonic() > deadline:
                continue
            for getter in (param.get_param_float, param.get_param_int):
                try:
                    out[name] = float(getter(name))
                    break
                except ParamError as exc:
                    log.debug("param %s via %s: %s", name, getter.__name__, exc)
        return out

    def _subscribe_telemetry(self) -> None:
        t = self._telemetry
        t.subscribe_position_velocity_ned(self._on_position_velocity_ned)
        t.subscribe_attitude_euler(self._on_attitude)
        t.subscribe_position(self._on_position)
        t.subscribe_in_air(lambda in_air, _ud: self._update(in_air=bool(in_air)))
        t.subscribe_battery(self._on_battery)
        t.subscribe_gps_info(self._on_gps_info)
        t.subscribe_home(self._on_home)
        t.subscribe_health(self._on_health)

    def _request_ardupilot_rates(self) -> None:
        rates = self._config.request_rates_hz
        for setter, message in _ARDUPILOT_RATES:
            hz = float(rates.get(message, 0.0))
            if hz <= 0:
                continue
            try:
                getattr(self._telemetry, setter)(hz)
            except TelemetryError as exc:
                log.warning("MAVSDK %s(%.1f) failed: %s", setter, hz, exc)
        ekf_hz = float(rates.get("EKF_STATUS_REPORT", 0.0))
        if ekf_hz > 0:
            self._set_message_interval(_EKF_STATUS_REPORT_ID, ekf_hz)

    def _set_message_interval(self, message_id: int, hz: float) -> None:
        """MAV_CMD_SET_MESSAGE_INTERVAL for a message MAVSDK has no set_rate_* for (fire and forget)."""
        command = {"target_system": self._target_system, "target_component": 1, "command": 511, "confirmation": 0,
                   "param1": float(message_id), "param2": 1e6 / hz, "param3": 0.0, "param4": 0.0, "param5": 0.0,
                   "param6": 0.0, "param7": 0.0}
        message = MavlinkMessage(message_name="COMMAND_LONG", system_id=self._config.sysid,
                                 component_id=self._config.compid, target_system_id=self._target_system,
                                 target_component_id=1, fields_json=json.dumps(command))
        try:
            self._direct.send_message(message)
        except MavlinkDirectError as exc:
            log.warning("MAVSDK could not request message %d at %.1f Hz: %s", message_id, hz, exc)

    def close(self) -> None:
        if self._closed:
            return
        self._closed = True
        self.stop_setpoints()
        if self._mavsdk is not None:
            # Releases the system, its plugins and subscriptions, then the connection and MAVSDK's threads.
            self._mavsdk.destroy()
            self._mavsdk = None

    # -- callbacks (MAVSDK's callback thread: never call a blocking MAVSDK function from here) ---------------
    def _update(self, **fields: Any) -> None:
        if self._gimbal is not None:
            self._gimbal.check()  # every telemetry update: has the gimbal gone silent?
        st = self._state.update(**fields)
        if self._sink is not None:
            self._sink.on_state(st)

    def _on_heartbeat(self, message: Any, _ud: Any) -> None:
        if message.system_id != self._target_system or message.component_id != 1:
            return
        try:
            fields = json.loads(message.fields_json)
            base_mode, custom_mode = int(fields["base_mode"]), int(fields["custom_mode"])
        except (ValueError, KeyError, TypeError) as exc:
            log.warning("unreadable HEARTBEAT from MAVSDK: %s (%s)", message.fields_json, exc)
            return
        if int(fields.get("type", 2)) == 6:  # a GCS on the same system id
            return
        self._heartbeat_seen = True
        mode = decode_mode(self.autopilot, base_mode, custom_mode)
        st = self._state.update(flight_mode=mode, armed=bool(base_mode & 128))
        if self._sink is not None:
            self._sink.on_heartbeat(st.time_s, mode)
            self._sink.on_state(st)

    def _on_ekf_status(self, message: Any, _ud: Any) -> None:
        if message.system_id != self._target_system:
            return
        try:
            self._ekf_flags = int(json.loads(message.fields_json)["flags"])
        except (ValueError, KeyError, TypeError) as exc:
            log.debug("unreadable EKF_STATUS_REPORT: %s", exc)

    def _on_status_text(self, status: Any, _ud: Any) -> None:
        if "using GPS" in str(status.text):
            self._ekf_gps_text = True

    def _on_position_velocity_ned(self, pv: Any, _ud: Any) -> None:
        p, v = pv.position, pv.velocity
        self._update(ned_position_m=(p.north_m, p.east_m, p.down_m), ned_velocity_m_s=(v.north_m_s, v.east_m_s, v.down_m_s))

    def _on_attitude(self, e: Any, _ud: Any) -> None:
        self._update(roll_deg=e.roll_deg, pitch_deg=e.pitch_deg, yaw_deg=e.yaw_deg % 360.0)

    def _on_position(self, p: Any, _ud: Any) -> None:
        if math.isfinite(p.latitude_deg) and math.isfinite(p.longitude_deg) and (p.latitude_deg or p.longitude_deg):
            self._last_global_position_s = self._clock()
        self._update(relative_alt_m=p.relative_altitude_m)

    def _on_battery(self, b: Any, _ud: Any) -> None:
        remaining = b.remaining_percent
        frac = remaining / 100.0 if math.isfinite(remaining) and remaining >= 0 else math.nan
        self._update(battery_remaining_frac=frac, battery_voltage_v=b.voltage_v)

    def _on_gps_info(self, g: Any, _ud: Any) -> None:
        self._update(gps_fix_type=int(g.fix_type), num_satellites=int(g.num_satellites))

    def _on_home(self, h: Any, _ud: Any) -> None:
        valid = math.isfinite(h.latitude_deg) and math.isfinite(h.longitude_deg)
        self._update(home_valid=valid, home_lat_deg=h.latitude_deg, home_lon_deg=h.longitude_deg,
                     home_alt_m=h.absolute_altitude_m)

    def _on_health(self, h: Any, _ud: Any) -> None:
        self._health = h
        self._update(position_valid=bool(h.is_local_position_ok and h.is_global_position_ok))

    # -- LinkBackend ---------------------------------------------------------------------------------------
    def _position_ok(self) -> bool:
        h = self._health
        if self.autopilot == "ardupilot":  # MAVSDK's health stays false there: a recent global position will do
            st = self._state.get()
            recent = self._clock() - self._last_global_position_s < 3.0
            return recent and all(math.isfinite(v) for v in st.ned_position_m)
        return bool(h is not None and h.is_local_position_ok and h.is_global_position_ok)

    def readiness(self) -> dict[str, bool]:
        h = self._health
        st = self._state.get()
        return {
            "heartbeat": self._heartbeat_seen,
            "position": self._position_ok(),
            "home": bool((h is not None and h.is_home_position_ok) or st.home_valid),
        }

    def ekf_uses_gps(self) -> bool:
        if self.autopilot == "ardupilot":
            flags = self._ekf_flags
            ekf_ok = flags is not None and bool(flags & _EKF_POS_HORIZ_ABS) and not flags & _EKF_CONST_POS_MODE
            return ekf_ok or self._ekf_gps_text
        h = self._health
        return bool(h is not None and h.is_global_position_ok and h.is_home_position_ok)

    def _offboard_plugin(self) -> Any:
        with self._offboard_lock:
            if self._offboard is None:
                if self._system is None:
                    raise FlightLinkError("MAVSDK link is not open")
                self._offboard = Offboard(self._system)
            return self._offboard

    def send_setpoint(self, cmd: VelocityBodyCmd) -> None:
        setpoint = VelocityBodyYawspeed(cmd.forward_m_s, cmd.right_m_s, cmd.down_m_s, cmd.yawspeed_deg_s)
        try:
            self._offboard_plugin().set_velocity_body(setpoint)
        except OffboardError as exc:
            raise FlightLinkError(f"MAVSDK set_velocity_body failed: {exc.result.name}") from exc

    def stop_setpoints(self) -> None:
        # Destroying the plugin ends MAVSDK's call-every re-send without a mode change (offboard.stop() would
        # switch to HOLD, overriding a pilot who just took over). A new plugin is made on the next send.
        with self._offboard_lock:
            offboard, self._offboard = self._offboard, None
        if offboard is not None:
            offboard.destroy()

    def set_mode(self, mode: str) -> None:
        # A mode change is idempotent, so an unanswered one (command or ACK lost on a lossy radio, after
        # MAVSDK's own retries) is tried again, command_retries times, as the pymavlink backend does.
        for attempt in range(self._config.command_retries + 1):
            try:
                self._set_mode_once(mode)
                return
            except LinkTimeout:
                if attempt >= self._config.command_retries:
                    raise
                log.warning("set mode %s: no answer, trying again (%d/%d)", mode, attempt + 1,
                            self._config.command_retries)

    def _set_mode_once(self, mode: str) -> None:
        action = self._action
        if action is None:
            raise FlightLinkError("MAVSDK link is not open")
        try:
            if mode == self.follow_mode:
                self._offboard_plugin().start()
            elif mode in (FlightMode.HOLD, FlightMode.BRAKE):
                # MAVSDK's hold is PX4 HOLD / ArduCopter BRAKE; offboard.stop() also ends its re-send.
                with self._offboard_lock:
                    offboard = self._offboard
                if offboard is not None and offboard.is_active():
                    offboard.stop()
                else:
                    action.hold()
            elif mode == FlightMode.RTL:
                action.return_to_launch()
            elif mode == FlightMode.LAND:
                action.land()
            else:
                raise ConfigError(
                    f"mode={mode!r} cannot be set through MAVSDK; allowed {self.follow_mode}, HOLD, BRAKE, RTL, LAND"
                )
        except (ActionError, OffboardError) as exc:
            _raise_for(f"set mode {mode}", exc)

    def arm(self) -> None:
        try:
            self._action.arm()
        except ActionError as exc:
            _raise_for("arm", exc)

    def takeoff(self, alt_m: float) -> None:
        try:
            self._action.set_takeoff_altitude(float(alt_m))
            self._action.takeoff()
        except ActionError as exc:
            _raise_for("takeoff", exc)


__all__ = ["ActionResult", "MavsdkBackend", "OffboardResult"]
