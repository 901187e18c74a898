"""pymavlink backend of the flight link: ArduPilot GUIDED (and PX4 OFFBOARD) over raw MAVLink.

The only link module that imports pymavlink. Reads telemetry on its own thread, answers COMMAND_ACKs to waiting
callers, asks ArduPilot for message rates after connecting, and sends body-frame velocity + yaw-rate setpoints.
"""
from __future__ import annotations

import logging
import math
import struct
import threading
import time
from typing import Any

from pymavlink import mavutil
from pymavlink.dialects.v20 import (
    common as mavlink2,  # gimbal v2 ids (the link switches to MAVLink 2 on its own)
)

from flight.control.gimbal import (
    FLAG_PITCH_LOCK,
    FLAG_ROLL_LOCK,
    FLAG_YAW_IN_EARTH_FRAME,
    FLAG_YAW_IN_VEHICLE_FRAME,
    GIMBAL_LOST_S,
    GimbalCmd,
    GimbalInfo,
    pitch_yaw_from_quaternion,
)
from flight.control.types import (
    CommandRejected,
    ConfigError,
    FlightLinkError,
    FlightMode,
    LinkTimeout,
    VelocityBodyCmd,
)
from flight.link.backend import TCP_REFUSED_RETRY_S, ConnectProgress, StateAssembler, TelemetrySink
from flight.link.config import LinkConfig
from flight.link.endpoint import Endpoint
from flight.link.modes import (
    MAV_MODE_FLAG_CUSTOM_MODE_ENABLED,
    MAV_MODE_FLAG_SAFETY_ARMED,
    copter_mode_number,
    decode_mode,
    px4_mode_numbers,
)

log = logging.getLogger(__name__)
mavlink = mavutil.mavlink

# velocity + yaw rate: position, acceleration and yaw ignored
VELOCITY_YAWRATE_TYPE_MASK = (
    mavlink.POSITION_TARGET_TYPEMASK_X_IGNORE
    | mavlink.POSITION_TARGET_TYPEMASK_Y_IGNORE
    | mavlink.POSITION_TARGET_TYPEMASK_Z_IGNORE
    | mavlink.POSITION_TARGET_TYPEMASK_AX_IGNORE
    | mavlink.POSITION_TARGET_TYPEMASK_AY_IGNORE
    | mavlink.POSITION_TARGET_TYPEMASK_AZ_IGNORE
    | mavlink.POSITION_TARGET_TYPEMASK_YAW_IGNORE
)
_AUTOPILOT_IDS = {"px4": mavlink.MAV_AUTOPILOT_PX4, "ardupilot": mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA}
_NON_VEHICLE_TYPES = {mavlink.MAV_TYPE_GCS, mavlink.MAV_TYPE_ONBOARD_CONTROLLER, mavlink.MAV_TYPE_GIMBAL,
                      mavlink.MAV_TYPE_CAMERA, mavlink.MAV_TYPE_ADSB}
_POSITION_STALE_S = 3.0


def result_name(result: int) -> str:
    """MAV_RESULT number as its name (MAV_RESULT_FAILED), or the number when unknown."""
    entry = mavlink.enums["MAV_RESULT"].get(result)
    return entry.name if entry is not None else str(result)


def command_name(command: int) -> str:
    entry = mavlink.enums["MAV_CMD"].get(command)
    return entry.name if entry is not None else f"MAV_CMD {command}"


_BYTEWISE_INT_FORMATS = {
    mavlink.MAV_PARAM_TYPE_UINT8: "<B3x",
    mavlink.MAV_PARAM_TYPE_INT8: "<b3x",
    mavlink.MAV_PARAM_TYPE_UINT16: "<H2x",
    mavlink.MAV_PARAM_TYPE_INT16: "<h2x",
    mavlink.MAV_PARAM_TYPE_UINT32: "<I",
    mavlink.MAV_PARAM_TYPE_INT32: "<i",
}


class _AckWaiter:
    def __init__(self) -> None:
        self.event = threading.Event()
        self.result: int | None = None
        self.in_progress = False


class PymavlinkBackend:
    """LinkBackend over pymavlink for PX4 and ArduPilot (see flight.link.backend.LinkBackend)."""

    name = "pymavlink"

    def __init__(self, endpoint: Endpoint, autopilot: str, config: LinkConfig, clock: Any = time.monotonic) -> None:
        self.autopilot = autopilot
        self.follow_mode = FlightMode.OFFBOARD if autopilot == "px4" else FlightMode.GUIDED
        self._endpoint = endpoint
        self._config = config
        self._clock = clock
        self._conn: Any = None
        self._sink: TelemetrySink | None = None
        self._send_lock = threading.Lock()
        self._command_lock = threading.Lock()
        self._ack_waiters: dict[int, _AckWaiter] = {}
        self._ack_lock = threading.Lock()
        self._state = StateAssembler(clock)
        self._target_system = 0
        self._target_component = 0
        self._heartbeat_seen = threading.Event()
        self._last_local_position_s = -math.inf
        self._last_attitude_s = -math.inf
        self._last_global_position_s = -math.inf
        self._seen_extended_sys_state = False
        self._ekf_flags: int | None = None
        self._ekf_gps_text = False
        self._home_alt_amsl_m = math.nan
        self._stop = threading.Event()
        self._reader: threading.Thread | None = None
        self._boot_s = clock()
        self._wrong_autopilot: str | None = None
        self._params: dict[str, float] = {}
        self._params_changed = threading.Condition()
        self._gimbal: GimbalInfo | None = None  # the gimbal manager found (GIMBAL_MANAGER_INFORMATION)
        self._gimbal_primary: tuple[int, int] = (0, 0)  # GIMBAL_MANAGER_STATUS: who has primary control
        self._last_gimbal_s = -math.inf

    # -- connection ----------------------------------------------------------------------------------------
    def open(self, sink: TelemetrySink, timeout_s: float) -> None:
        self._sink = sink
        url = self._endpoint.pymavlink_url()
        kwargs: dict[str, Any] = {
            "source_system": self._config.sysid,
            "source_component": self._config.compid,
            "autoreconnect": self._endpoint.kind == "tcpout",
        }
        if self._endpoint.kind == "serial":
            kwargs["baud"] = self._endpoint.baud
        started = self._clock()
        if self._endpoint.kind == "tcpout":
            kwargs["retries"] = 1  # one attempt per call: the refusal loop below reports progress
            kwargs["reconnect_delay"] = 0.5
            self._conn = self._connect_tcp(url, kwargs, min(timeout_s, TCP_REFUSED_RETRY_S))
        else:
            try:
                self._conn = mavutil.mavlink_connection(url, **kwargs)
            except (OSError, ValueError) as exc:
                raise LinkTimeout(
                    f"could not open {self._endpoint.mavsdk_url()} ({url} for pymavlink): {exc}"
                ) from exc
        self._reader = threading.Thread(target=self._read_loop, name="pymavlink-reader", daemon=True)
        self._reader.start()
        deadline = started + timeout_s
        progress = ConnectProgress(f"HEARTBEAT from the {self.autopilot} autopilot at {url}", timeout_s,
                                   "check that the vehicle / SITL runs, link.url and link.autopilot", self._clock)
        while not self._heartbeat_seen.is_set():
            if self._wrong_autopilot:
                raise ConfigError(
                    f"link.autopilot={self.autopilot!r} but the vehicle at {url} reports autopilot "
                    f"{self._wrong_autopilot}; allowed here: the autopilot the vehicle runs"
                )
            if self._clock() >= deadline:
                raise LinkTimeout(
                    f"no HEARTBEAT from an autopilot at {url} within {timeout_s:.1f} s "
                    f"(is the vehicle running and the URL right? listening/sending as {self._endpoint.kind})"
                )
            progress.tick()
            self._send_gcs_heartbeat()
            self._heartbeat_seen.wait(0.1)
        self._request_streams()

    def _connect_tcp(self, url: str, kwargs: dict[str, Any], window_s: float) -> Any:
        """Connect to a TCP port, retrying a refusal (an autopilot still starting) for `window_s` with progress
        lines; then a LinkTimeout saying nothing listens there."""
        progress = ConnectProgress(f"{url} to accept the TCP connection", window_s,
                                   "check that the autopilot / SITL runs and listens there (link.url)", self._clock)
        deadline = self._clock() + window_s
        while True:
            try:
                return mavutil.mavlink_connection(url, **kwargs)
            except ConnectionRefusedError as exc:
                if self._clock() >= deadline:
                    raise LinkTimeout(
                        f"connection refused at {url} for {window_s:.0f} s: nothing listens there; check that "
                        "the autopilot / SITL runs and link.url"
                    ) from exc
                progress.tick(f"refused ({exc.strerror or exc})")
                time.sleep(0.5)
            except (OSError, ValueError) as exc:
                raise LinkTimeout(
                    f"could not open {self._endpoint.mavsdk_url()} ({url} for pymavlink): {exc}"
                ) from exc

    def close(self) -> None:
        self._stop.set()
        if self._reader is not None and self._reader is not threading.current_thread():
            self._reader.join(timeout=2.0)
        if self._conn is not None:
            try:
                self._conn.close()
            except OSError as exc:
                log.debug("closing the pymavlink connection: %s", exc)
            self._conn = None

    def _send(self, build: Any) -> None:
        conn = self._conn
        if conn is None:
            raise FlightLinkError("pymavlink link is closed")
        with self._send_lock:
            build(conn.mav)

    def _send_gcs_heartbeat(self) -> None:
        try:
            self._send(lambda mav: mav.heartbeat_send(mavlink.MAV_TYPE_GCS, mavlink.MAV_AUTOPILOT_INVALID, 0, 0, 0))
        except (OSError, FlightLinkError) as exc:
            log.debug("GCS heartbeat not sent: %s", exc)

    def _request_streams(self) -> None:
        """ArduPilot streams nothing by default: ask for each message at the configured rate (PX4: only home)."""
        if self.autopilot == "ardupilot":
            for name, hz in self._config.request_rates_hz.items():
                msg_id = getattr(mavlink, f"MAVLINK_MSG_ID_{name}", None)
                if msg_id is None:
                    log.warning("request_rates_hz: unknown MAVLink message %s, skipped", name)
                    continue
                interval_us = -1 if hz <= 0 else int(1e6 / hz)
                self._command_long_nowait(mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, msg_id, interval_us)
        if self._config.heartbeat_rate_hz > 0:
            # Both autopilots beat at 1 Hz by default; the mode (pilot takeover) is only in HEARTBEAT.
            self._command_long_nowait(mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, mavlink.MAVLINK_MSG_ID_HEARTBEAT,
                                      int(1e6 / self._config.heartbeat_rate_hz))
        self._command_long_nowait(mavlink.MAV_CMD_REQUEST_MESSAGE, mavlink.MAVLINK_MSG_ID_HOME_POSITION)
        if self._gimbal is None:  # gimbal manager discovery (gimbal protocol v2); no answer = no gimbal
            self._command_long_nowait(mavlink.MAV_CMD_REQUEST_MESSAGE, mavlink2.MAVLINK_MSG_ID_GIMBAL_MANAGER_INFORMATION)

    # -- receive -------------------------------------------------------------------------------------------
    def _read_loop(self) -> None:
        last_gcs_heartbeat = 0.0
        last_request = self._clock()
        while not self._stop.is_set():
            conn = self._conn
            if conn is None:
                return
            now = self._clock()
            if now - last_gcs_heartbeat >= 1.0:
                self._send_gcs_heartbeat()
                last_gcs_heartbeat = now
            if self._target_system and now - last_request >= 2.0 and self._needs_streams(now):
                # Home is set only after the GPS fix; an ArduPilot that rebooted has forgotten our rates.
                log.info("telemetry incomplete: asking again for message rates / home")
                self._request_streams()
                last_request = now
            try:
                msg = conn.recv_match(blocking=True, timeout=0.05)
            except (OSError, ValueError) as exc:
                if self._stop.is_set():
                    return
                log.debug("pymavlink receive error: %s", exc)
                time.sleep(0.05)
                continue
            self._check_gimbal(now)
            if msg is None:
                continue
            try:
                self._handle(msg)
            except (AttributeError, TypeError, ValueError) as exc:  # a malformed message must not stop the reader
                log.warning("ignoring %s: %s", msg.get_type(), exc)

    def _handle(self, msg: Any) -> None:
        mtype = msg.get_type()
        if mtype == "BAD_DATA":
            return
        if mtype == "PARAM_VALUE":
            self._on_param_value(msg)
            return
        src_system = msg.get_srcSystem()
        if mtype == "HEARTBEAT":
            if msg.type in _NON_VEHICLE_TYPES or msg.autopilot == mavlink.MAV_AUTOPILOT_INVALID:
                return
            if self._target_system == 0:
                expected = _AUTOPILOT_IDS[self.autopilot]
                if msg.autopilot != expected:
                    entry = mavlink.enums["MAV_AUTOPILOT"].get(msg.autopilot)
                    self._wrong_autopilot = entry.name if entry else str(msg.autopilot)
                    return
                self._target_system, self._target_component = src_system, msg.get_srcComponent()
                log.info("autopilot found: system %d component %d", self._target_system, self._target_component)
            if src_system != self._target_system or msg.get_srcComponent() != self._target_component:
                return
            mode = decode_mode(self.autopilot, msg.base_mode, msg.custom_mode)
            armed = bool(msg.base_mode & MAV_MODE_FLAG_SAFETY_ARMED)
            st = self._state.update(flight_mode=mode, armed=armed)
            if not self._seen_extended_sys_state:
                st = self._state.update(in_air=armed and st.relative_alt_m > 0.3)
            self._heartbeat_seen.set()
            if self._sink is not None:
                self._sink.on_heartbeat(st.time_s, mode)
                self._sink.on_state(st)
            return
        if self._target_system == 0 or src_system != self._target_system:
            return
        now = self._clock()
        st = None
        if mtype == "ATTITUDE":
            self._last_attitude_s = now
            st = self._state.update(
                roll_deg=math.degrees(msg.roll), pitch_deg=math.degrees(msg.pitch),
                yaw_deg=math.degrees(msg.yaw) % 360.0,
            )
        elif mtype == "LOCAL_POSITION_NED":
            self._last_local_position_s = now
            st = self._state.update(ned_position_m=(msg.x, msg.y, msg.z), ned_velocity_m_s=(msg.vx, msg.vy, msg.vz),
                                    position_valid=self._position_ok(now))
        elif mtype == "GLOBAL_POSITION_INT":
            if msg.lat != 0 or msg.lon != 0:
                self._last_global_position_s = now
            st = self._state.update(relative_alt_m=msg.relative_alt / 1000.0, position_valid=self._position_ok(now))
        elif mtype == "SYS_STATUS":
            fields: dict[str, Any] = {}
            if msg.voltage_battery not in (0, 0xFFFF):
                fields["battery_voltage_v"] = msg.voltage_battery / 1000.0
            if msg.battery_remaining >= 0:
                fields["battery_remaining_frac"] = msg.battery_remaining / 100.0
            if fields:
                st = self._state.update(**fields)
        elif mtype == "BATTERY_STATUS":
            if msg.battery_remaining >= 0:
                st = self._state.update(battery_remaining_frac=msg.battery_remaining / 100.0)
        elif mtype == "GPS_RAW_INT":
            st = self._state.update(gps_fix_type=int(msg.fix_type), num_satellites=int(msg.satellites_visible))
        elif mtype == "HOME_POSITION":
            self._home_alt_amsl_m = msg.altitude / 1000.0
            st = self._state.update(home_valid=True, home_lat_deg=msg.latitude / 1e7, home_lon_deg=msg.longitude / 1e7,
                                    home_alt_m=msg.altitude / 1000.0)
        elif mtype == "EXTENDED_SYS_STATE":
            self._seen_extended_sys_state = True
            in_air = msg.landed_state in (mavlink.MAV_LANDED_STATE_IN_AIR, mavlink.MAV_LANDED_STATE_TAKEOFF,
                                          mavlink.MAV_LANDED_STATE_LANDING)
            st = self._state.update(in_air=in_air)
        elif mtype == "EKF_STATUS_REPORT":
            self._ekf_flags = int(msg.flags)
        elif mtype == "STATUSTEXT":
            text = str(msg.text)
            if "using GPS" in text:
                self._ekf_gps_text = True
            log.info("autopilot says: %s", text)
        elif mtype == "COMMAND_ACK":
            self._on_ack(int(msg.command), int(msg.result))
        elif mtype.startswith("GIMBAL_"):
            st = self._on_gimbal(msg, now)
        if st is not None and self._sink is not None:
            self._sink.on_state(st)

    # -- gimbal (protocol v2: the manager in the autopilot or a companion, the device reporting its attitude) ----
    def _on_gimbal(self, msg: Any, now: float) -> Any:
        mtype = msg.get_type()
        if mtype == "GIMBAL_MANAGER_INFORMATION":
            if self._gimbal is None:
                self._gimbal = GimbalInfo(
                    manager_compid=msg.get_srcComponent(), device_id=int(msg.gimbal_device_id),
                    pitch_min_deg=math.degrees(msg.pitch_min), pitch_max_deg=math.degrees(msg.pitch_max),
                    yaw_min_deg=math.degrees(msg.yaw_min), yaw_max_deg=math.degrees(msg.yaw_max),
                    cap_flags=int(msg.cap_flags))
                log.info("gimbal manager found: component %d, device %d, pitch %.0f..%.0f deg",
                         self._gimbal.manager_compid, self._gimbal.device_id, self._gimbal.pitch_min_deg,
                         self._gimbal.pitch_max_deg)
        elif mtype == "GIMBAL_MANAGER_STATUS":
            self._gimbal_primary = (int(msg.primary_control_sysid), int(msg.primary_control_compid))
        elif mtype == "GIMBAL_DEVICE_ATTITUDE_STATUS":
            if self._gimbal is not None and getattr(msg, "gimbal_device_id", 0) not in (0, self._gimbal.device_id) \
                    and msg.get_srcComponent() != self._gimbal.device_id:
                return None
            pitch, yaw = pitch_yaw_from_quaternion(msg.q)
            if msg.flags & FLAG_YAW_IN_EARTH_FRAME and not msg.flags & FLAG_YAW_IN_VEHICLE_FRAME:
                heading = self._state.get().yaw_deg
                yaw = (yaw - heading + 540.0) % 360.0 - 180.0 if math.isfinite(heading) else math.nan
            if not all(math.isfinite(v) for v in (pitch,)):
                return None
            if not math.isfinite(self._last_gimbal_s) or now - self._last_gimbal_s > GIMBAL_LOST_S:
                log.info("gimbal attitude reported: pitch %.1f deg", pitch)
            self._last_gimbal_s = now
            return self._state.update(gimbal_pitch_deg=pitch, gimbal_yaw_deg=yaw)
        return None

    def _check_gimbal(self, now: float) -> None:
        """A gimbal silent for GIMBAL_LOST_S is gone: its attitude leaves the state (the fixed mount applies)."""
        if math.isfinite(self._last_gimbal_s) and now - self._last_gimbal_s > GIMBAL_LOST_S:
            self._last_gimbal_s = -math.inf
            log.warning("gimbal lost: no GIMBAL_DEVICE_ATTITUDE_STATUS for %.1f s; fixed-mount camera from now on",
                        GIMBAL_LOST_S)
            st = self._state.update(gimbal_pitch_deg=math.nan, gimbal_yaw_deg=math.nan)
            if self._sink is not None:
                self._sink.on_state(st)

    def gimbal_info(self) -> GimbalInfo | None:
        return self._gimbal

    def take_gimbal_control(self) -> None:
        """MAV_CMD_DO_GIMBAL_MANAGER_CONFIGURE: us (sysid/compid) as primary control; CommandRejected on refusal."""
        info = self._gimbal
        if info is None:
            raise FlightLinkError("take_gimbal_control: no gimbal manager found")
        self.command_long("gimbal: take control", mavlink2.MAV_CMD_DO_GIMBAL_MANAGER_CONFIGURE, self._config.sysid,
                          self._config.compid, -1, -1, 0, 0, info.device_id, component=info.manager_compid)

    def release_gimbal_control(self) -> None:
        """CONFIGURE with -3 (remove control if in control): the gimbal stays at its last angle."""
        info = self._gimbal
        if info is not None:
            self.command_long("gimbal: release control", mavlink2.MAV_CMD_DO_GIMBAL_MANAGER_CONFIGURE, -3, -3, -1, -1,
                              0, 0, info.device_id, component=info.manager_compid)

    def send_gimbal_setpoint(self, cmd: GimbalCmd) -> None:
        """GIMBAL_MANAGER_SET_PITCHYAW: pitch from the horizon (locked), yaw in the vehicle frame; rates unused."""
        info = self._gimbal
        if info is None:
            raise FlightLinkError("send_gimbal_setpoint: no gimbal manager found")
        flags = FLAG_ROLL_LOCK | FLAG_PITCH_LOCK | FLAG_YAW_IN_VEHICLE_FRAME
        if not hasattr(self._conn.mav if self._conn is not None else None, "gimbal_manager_set_pitchyaw_send"):
            raise FlightLinkError("send_gimbal_setpoint: the link speaks MAVLink 1 (no gimbal protocol v2)")
        self._send(lambda mav: mav.gimbal_manager_set_pitchyaw_send(
            self._target_system, info.manager_compid, flags, info.device_id, math.radians(cmd.pitch_deg),
            math.radians(cmd.yaw_deg), math.nan, math.nan))

    def _needs_streams(self, now: float) -> bool:
        if not self._state.get().home_valid:
            return True
        return self.autopilot == "ardupilot" and now - self._last_attitude_s > 3.0

    def _position_ok(self, now: float) -> bool:
        return (now - self._last_local_position_s < _POSITION_STALE_S
                and now - self._last_global_position_s < _POSITION_STALE_S)

    # -- commands ------------------------------------------------------------------------------------------
    def _on_ack(self, command: int, result: int) -> None:
        with self._ack_lock:
            waiter = self._ack_waiters.get(command)
        if waiter is None:
            if result != mavlink.MAV_RESULT_ACCEPTED:
                log.debug("%s answered %s", command_name(command), result_name(result))
            return
        if result == mavlink.MAV_RESULT_IN_PROGRESS:
            waiter.in_progress = True
            return
        waiter.result = result
        waiter.event.set()

    def _command_long_send(self, command: int, params: tuple[float, ...], confirmation: int,
                           component: int | None = None) -> None:
        p = list(params) + [0.0] * (7 - len(params))
        comp = self._target_component if component is None else component
        self._send(lambda mav: mav.command_long_send(self._target_system, comp, command, confirmation, *p))

    def _command_long_nowait(self, command: int, *params: float) -> None:
        try:
            self._command_long_send(command, tuple(float(x) for x in params), 0)
        except (OSError, FlightLinkError) as exc:
            log.warning("%s not sent: %s", command_name(command), exc)

    def command_long(self, what: str, command: int, *params: float, component: int | None = None) -> None:
        """Send COMMAND_LONG and wait for its ACK (retrying); CommandRejected unless ACCEPTED."""
        with self._command_lock:
            waiter = _AckWaiter()
            with self._ack_lock:
                self._ack_waiters[command] = waiter
            try:
                for attempt in range(self._config.command_retries + 1):
                    self._command_long_send(command, tuple(float(x) for x in params), attempt, component)
                    deadline = self._clock() + self._config.command_ack_timeout_s
                    while not waiter.event.wait(max(0.0, deadline - self._clock())):
                        if waiter.in_progress:  # the autopilot is working on it: keep waiting
                            waiter.in_progress = False
                            deadline = self._clock() + self._config.command_ack_timeout_s
                            continue
                        break
                    if waiter.event.is_set():
                        break
                    log.info("%s: no COMMAND_ACK (try %d)", what, attempt + 1)
            finally:
                with self._ack_lock:
                    self._ack_waiters.pop(command, None)
        if not waiter.event.is_set():
            raise LinkTimeout(
                f"{what}: no COMMAND_ACK for {command_name(command)} after {self._config.command_retries + 1} tries "
                f"of {self._config.command_ack_timeout_s:.1f} s"
            )
        if waiter.result != mavlink.MAV_RESULT_ACCEPTED:
            raise CommandRejected(what, result_name(int(waiter.result)), command_name(command))

    def _on_param_value(self, msg: Any) -> None:
        name = msg.param_id.decode("ascii", "replace") if isinstance(msg.param_id, bytes) else str(msg.param_id)
        name = name.rstrip("\x00")
        value = float(msg.param_value)
        fmt = _BYTEWISE_INT_FORMATS.get(msg.param_type)
        if self.autopilot == "px4" and fmt is not None:  # PX4 carries integers bit-for-bit in the float
            value = float(struct.unpack(fmt, struct.pack("<f", msg.param_value))[0])
        with self._params_changed:
            self._params[name] = value
            self._params_changed.notify_all()

    def read_params(self, names: list[str], timeout_s: float) -> dict[str, float | None]:
        """PARAM_REQUEST_READ each name (re-asked once halfway); None for a name the autopilot does not answer."""
        wanted = list(dict.fromkeys(names))
        with self._params_changed:
            for name in wanted:
                self._params.pop(name, None)

        def ask(missing: list[str]) -> None:
            for name in missing:
                self._send(lambda mav, n=name: mav.param_request_read_send(
                    self._target_system, self._target_component, n.encode("ascii"), -1))

        ask(wanted)
        deadline = self._clock() + timeout_s
        asked_again = False
        with self._params_changed:
            while True:
                missing = [n for n in wanted if n not in self._params]
                remaining = deadline - self._clock()
                if not missing or remaining <= 0:
                    break
                if not asked_again and remaining < timeout_s / 2:
                    asked_again = True
                    self._params_changed.release()
                    try:
                        ask(missing)
                    finally:
                        self._params_changed.acquire()
                self._params_changed.wait(min(0.1, remaining))
            return {n: self._params.get(n) for n in wanted}

    # -- LinkBackend ---------------------------------------------------------------------------------------
    def readiness(self) -> dict[str, bool]:
        st = self._state.get()
        now = self._clock()
        return {"heartbeat": self._heartbeat_seen.is_set(), "position": self._position_ok(now),
                "home": st.home_valid}

    def ekf_uses_gps(self) -> bool:
        if self._ekf_flags is not None:
            flags = self._ekf_flags
            if flags & mavlink.EKF_POS_HORIZ_ABS and not flags & mavlink.EKF_CONST_POS_MODE:
                return True
        if self._ekf_gps_text:
            return True
        if self.autopilot == "px4" and self._ekf_flags is None:
            st = self._state.get()
            return st.gps_fix_type >= 3 and self._position_ok(self._clock()) and st.home_valid
        return False

    def send_setpoint(self, cmd: VelocityBodyCmd) -> None:
        frame = mavlink.MAV_FRAME_BODY_NED if self.autopilot == "px4" else mavlink.MAV_FRAME_BODY_OFFSET_NED
        time_boot_ms = int((self._clock() - self._boot_s) * 1000) & 0xFFFFFFFF
        yaw_rate_rad_s = math.radians(cmd.yawspeed_deg_s)
        self._send(lambda mav: mav.set_position_target_local_ned_send(
            time_boot_ms, self._target_system, self._target_component, frame, VELOCITY_YAWRATE_TYPE_MASK,
            0.0, 0.0, 0.0, cmd.forward_m_s, cmd.right_m_s, cmd.down_m_s, 0.0, 0.0, 0.0, 0.0, yaw_rate_rad_s))

    def stop_setpoints(self) -> None:
        """Nothing to do: pymavlink re-sends nothing by itself."""

    def set_mode(self, mode: str) -> None:
        if self.autopilot == "px4":
            main, sub = px4_mode_numbers(mode)
            self.command_long(f"set mode {mode}", mavlink.MAV_CMD_DO_SET_MODE, MAV_MODE_FLAG_CUSTOM_MODE_ENABLED,
                              main, sub)
        else:
            self.command_long(f"set mode {mode}", mavlink.MAV_CMD_DO_SET_MODE, MAV_MODE_FLAG_CUSTOM_MODE_ENABLED,
                              copter_mode_number(mode))

    def arm(self) -> None:
        if self.autopilot == "ardupilot":  # ArduCopter takes off on NAV_TAKEOFF only in GUIDED
            self.set_mode(FlightMode.GUIDED)
        self.command_long("arm", mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1)

    def takeoff(self, alt_m: float) -> None:
        if self.autopilot == "px4":
            # PX4 takes an AMSL altitude in param 7; NaN latitude/longitude/yaw keep the current ones.
            if not math.isfinite(self._home_alt_amsl_m):
                raise LinkTimeout("takeoff: no HOME_POSITION yet, PX4 needs it for the AMSL take-off altitude")
            self.command_long("takeoff", mavlink.MAV_CMD_NAV_TAKEOFF, -1, 0, 0, math.nan, math.nan, math.nan,
                              self._home_alt_amsl_m + alt_m)
        else:
            self.command_long("takeoff", mavlink.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, alt_m)
