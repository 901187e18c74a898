"""The backend-independent flight link: config, fixed-rate setpoint sender, stale-command decay, safe stop.

`connect(url, autopilot=..., backend=...)` opens a MAVSDK or pymavlink backend and wraps it in a FlightLink.
"""
from __future__ import annotations

import dataclasses
import logging
import math
import re
import threading
import time
from collections import deque
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from types import MappingProxyType
from typing import Any, Protocol

from flight.history import StateHistory
from flight.types import (
    ZERO_CMD,
    BadUrl,
    CommandRejected,
    ConfigError,
    FlightMode,
    LinkLost,
    LinkTimeout,
    VehicleState,
    VelocityBodyCmd,
)

log = logging.getLogger(__name__)

AUTOPILOTS = ("px4", "ardupilot")
BACKENDS = ("mavsdk", "pymavlink")
DEFAULT_BACKEND = {"px4": "mavsdk", "ardupilot": "pymavlink"}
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

# ArduPilot streams nothing until asked; these are the messages the link reads, at the rates it asks for.
DEFAULT_REQUEST_RATES_HZ: Mapping[str, float] = MappingProxyType(
    {
        "ATTITUDE": 20.0,
        "LOCAL_POSITION_NED": 10.0,
        "GLOBAL_POSITION_INT": 10.0,
        "SYS_STATUS": 2.0,
        "GPS_RAW_INT": 2.0,
        "BATTERY_STATUS": 1.0,
        "EXTENDED_SYS_STATE": 2.0,
        "HOME_POSITION": 0.5,
        "EKF_STATUS_REPORT": 2.0,
    }
)


# --- configuration ------------------------------------------------------------------------------------------
def _check_range(name: str, value: object, lo: float, hi: float, integer: bool = False) -> None:
    ok_type = isinstance(value, int) if integer else isinstance(value, (int, float))
    if isinstance(value, bool) or not ok_type or not math.isfinite(float(value)) or not lo <= value <= hi:
        kind = "an integer" if integer else "a number"
        raise ConfigError(f"link.{name}={value!r} is out of range; allowed {kind} in {lo}..{hi}")


@dataclass(frozen=True)
class LinkConfig:
    """Everything the link needs besides the URL; values are validated on construction."""

    setpoint_rate_hz: float = 20.0  # the stream's floor rate: re-sent at least this often (PX4 needs > 2 Hz)
    # a fresh command is sent at once (and the floor timer restarts from it) instead of at the next tick:
    # saves up to one period of latency; the stream then runs at the command rate, capped below
    send_on_new_command: bool = True
    max_setpoint_rate_hz: float = 50.0  # cap on the stream when commands arrive faster (send_on_new_command)
    command_timeout_s: float = 0.5  # a command older than this is replaced by zero velocity (hover)
    link_loss_s: float = 1.5  # no HEARTBEAT for this long sets `events.link_lost`
    max_forward_m_s: float = 8.0  # last-line clamp on forward speed
    max_backward_m_s: float = 3.0  # last-line clamp on backward speed
    max_lateral_m_s: float = 4.0  # last-line clamp on |right| speed
    max_vertical_m_s: float = 1.5  # last-line clamp on |down| speed
    max_yawspeed_deg_s: float = 60.0  # last-line clamp on |yaw rate|
    ardupilot_hold_mode: str = "BRAKE"  # mode stop_follow switches ArduPilot to: BRAKE or LOITER
    request_rates_hz: Mapping[str, float] = field(default_factory=lambda: dict(DEFAULT_REQUEST_RATES_HZ))
    # HEARTBEAT rate asked of the autopilot (both): a mode change shows within one period (0 = keep its 1 Hz)
    heartbeat_rate_hz: float = 10.0
    history_s: float = 5.0  # how far back link.history keeps states
    sysid: int = 245  # our MAVLink system id (245: ground station range)
    compid: int = 190  # our MAVLink component id (190: MAV_COMP_ID_MISSIONPLANNER)
    connect_timeout_s: float = 10.0  # wait this long for the first autopilot HEARTBEAT in connect()
    command_ack_timeout_s: float = 1.0  # wait per try for a COMMAND_ACK
    command_retries: int = 2  # re-sends of an unanswered command before giving up
    mode_change_timeout_s: float = 3.0  # wait for the HEARTBEAT to show a requested mode
    prime_setpoints: int = 5  # PX4: setpoints streamed before asking for OFFBOARD

    def __post_init__(self) -> None:
        _check_range("setpoint_rate_hz", self.setpoint_rate_hz, 2.5, 200.0)
        if not isinstance(self.send_on_new_command, bool):
            raise ConfigError(f"link.send_on_new_command={self.send_on_new_command!r} must be true or false")
        _check_range("max_setpoint_rate_hz", self.max_setpoint_rate_hz, 2.5, 200.0)
        if self.max_setpoint_rate_hz < self.setpoint_rate_hz:
            raise ConfigError(
                f"link.max_setpoint_rate_hz={self.max_setpoint_rate_hz!r} is below link.setpoint_rate_hz="
                f"{self.setpoint_rate_hz!r}; allowed: at least setpoint_rate_hz"
            )
        _check_range("command_timeout_s", self.command_timeout_s, 0.02, 2.5)
        _check_range("link_loss_s", self.link_loss_s, 0.1, 60.0)
        _check_range("max_forward_m_s", self.max_forward_m_s, 0.0, 30.0)
        _check_range("max_backward_m_s", self.max_backward_m_s, 0.0, 30.0)
        _check_range("max_lateral_m_s", self.max_lateral_m_s, 0.0, 30.0)
        _check_range("max_vertical_m_s", self.max_vertical_m_s, 0.0, 10.0)
        _check_range("max_yawspeed_deg_s", self.max_yawspeed_deg_s, 0.0, 360.0)
        if self.ardupilot_hold_mode not in ("BRAKE", "LOITER"):
            raise ConfigError(
                f"link.ardupilot_hold_mode={self.ardupilot_hold_mode!r} is not allowed; allowed 'BRAKE' or 'LOITER'"
            )
        if not isinstance(self.request_rates_hz, Mapping):
            raise ConfigError(
                f"link.request_rates_hz={self.request_rates_hz!r} must be a mapping of MAVLink message name to Hz"
            )
        for name, hz in self.request_rates_hz.items():
            if not isinstance(name, str) or not re.fullmatch(r"[A-Z0-9_]+", name):
                raise ConfigError(f"link.request_rates_hz key {name!r} is not a MAVLink message name (A-Z, 0-9, _)")
            _check_range(f"request_rates_hz.{name}", hz, 0.0, 200.0)
        _check_range("heartbeat_rate_hz", self.heartbeat_rate_hz, 0.0, 50.0)
        _check_range("history_s", self.history_s, 0.1, 600.0)
        _check_range("sysid", self.sysid, 1, 255, integer=True)
        _check_range("compid", self.compid, 1, 255, integer=True)
        _check_range("connect_timeout_s", self.connect_timeout_s, 0.1, 600.0)
        _check_range("command_ack_timeout_s", self.command_ack_timeout_s, 0.05, 30.0)
        _check_range("command_retries", self.command_retries, 0, 10, integer=True)
        _check_range("mode_change_timeout_s", self.mode_change_timeout_s, 0.1, 60.0)
        _check_range("prime_setpoints", self.prime_setpoints, 1, 100, integer=True)

    @classmethod
    def from_mapping(cls, values: Mapping[str, Any]) -> LinkConfig:
        """Build from a YAML-style mapping; unknown keys are errors naming the allowed ones."""
        known = {f.name for f in dataclasses.fields(cls)}
        unknown = sorted(set(values) - known)
        if unknown:
            raise ConfigError(f"link: unknown key(s) {unknown}; allowed keys: {sorted(known)}")
        return cls(**dict(values))

    def with_overrides(self, **overrides: Any) -> LinkConfig:
        """A copy with some fields replaced (the `**limits` of `connect`), validated the same way."""
        known = {f.name for f in dataclasses.fields(self)}
        unknown = sorted(set(overrides) - known)
        if unknown:
            raise ConfigError(f"link: unknown key(s) {unknown}; allowed keys: {sorted(known)}")
        return dataclasses.replace(self, **overrides)


# --- command clamping (pure) ----------------------------------------------------------------------------------
def clamp_command(cmd: VelocityBodyCmd, config: LinkConfig) -> tuple[VelocityBodyCmd, bool]:
    """Clamp a command to the configured limits; NaN/inf components become 0. Returns (command, was_changed)."""

    def limit(value: float, lo: float, hi: float) -> float:
        if not math.isfinite(value):
            return 0.0
        return min(max(value, lo), hi)

    out = VelocityBodyCmd(
        forward_m_s=limit(cmd.forward_m_s, -config.max_backward_m_s, config.max_forward_m_s),
        right_m_s=limit(cmd.right_m_s, -config.max_lateral_m_s, config.max_lateral_m_s),
        down_m_s=limit(cmd.down_m_s, -config.max_vertical_m_s, config.max_vertical_m_s),
        yawspeed_deg_s=limit(cmd.yawspeed_deg_s, -config.max_yawspeed_deg_s, config.max_yawspeed_deg_s),
    )
    changed = not cmd.is_finite() or out != cmd
    return out, changed


# --- URLs -----------------------------------------------------------------------------------------------------
URL_FORMS = (
    "udpin://HOST:PORT or udpin:HOST:PORT (listen), udpout://HOST:PORT or udpout:HOST:PORT (send to), "
    "udp:HOST:PORT (pymavlink spelling of udpin), tcpout://HOST:PORT or tcp:HOST:PORT (connect to), "
    "tcpin://HOST:PORT or tcpin:HOST:PORT (listen), serial:///dev/ttyX:BAUD or /dev/ttyX[,BAUD] or COM3[,BAUD]"
)


@dataclass(frozen=True)
class Endpoint:
    """A parsed connection URL, independent of how either library spells it."""

    kind: str  # udpin | udpout | tcpout | tcpin | serial
    host: str = ""
    port: int = 0
    device: str = ""
    baud: int = 57600

    def mavsdk_url(self) -> str:
        if self.kind == "serial":
            return f"serial://{self.device}:{self.baud}"
        return f"{self.kind}://{self.host}:{self.port}"

    def pymavlink_url(self) -> str:
        if self.kind == "serial":
            return self.device
        spelling = {"udpin": "udpin", "udpout": "udpout", "tcpout": "tcp", "tcpin": "tcpin"}[self.kind]
        return f"{spelling}:{self.host}:{self.port}"


_NET = re.compile(r"^(?P<scheme>udpin|udpout|udp|tcpout|tcpin|tcp)(?::/{0,2}|://)(?P<host>[^:/]*):(?P<port>\d+)$")
_SERIAL_MAVSDK = re.compile(r"^serial://(?P<device>/?[^:]+)(?::(?P<baud>\d+))?$")
_SERIAL_PLAIN = re.compile(r"^(?P<device>/dev/[^,:]+|COM\d+)(?:[,:](?P<baud>\d+))?$")


def parse_url(url: str) -> Endpoint:
    """Parse a MAVSDK- or pymavlink-style URL; raise BadUrl naming the URL and the accepted forms."""
    if not isinstance(url, str) or not url.strip():
        raise BadUrl(f"bad connection URL {url!r}; accepted forms: {URL_FORMS}")
    text = url.strip()
    m = _NET.match(text)
    if m:
        scheme = m.group("scheme")
        host = m.group("host") or ("0.0.0.0" if scheme in ("udpin", "udp", "tcpin") else "")
        port = int(m.group("port"))
        if not host:
            raise BadUrl(f"bad connection URL {url!r}: missing host; accepted forms: {URL_FORMS}")
        if not 0 < port < 65536:
            raise BadUrl(f"bad connection URL {url!r}: port {port} outside 1..65535; accepted forms: {URL_FORMS}")
        kind = {"udp": "udpin", "tcp": "tcpout"}.get(scheme, scheme)
        return Endpoint(kind=kind, host=host, port=port)
    for pattern in (_SERIAL_MAVSDK, _SERIAL_PLAIN):
        m = pattern.match(text)
        if m:
            baud = int(m.group("baud") or 57600)
            return Endpoint(kind="serial", device=m.group("device"), baud=baud)
    raise BadUrl(f"bad connection URL {url!r}; accepted forms: {URL_FORMS}")


# --- flight-mode numbering (pure) ----------------------------------------------------------------------------
MAV_MODE_FLAG_CUSTOM_MODE_ENABLED = 1
MAV_MODE_FLAG_SAFETY_ARMED = 128

# PX4 custom_mode = main_mode << 16 | sub_mode << 24 (px4_custom_mode.h)
_PX4_MODES: dict[tuple[int, int], str] = {
    (1, 0): FlightMode.MANUAL,
    (2, 0): FlightMode.ALTCTL,
    (3, 0): FlightMode.POSCTL,
    (4, 1): FlightMode.HOLD,  # AUTO.READY
    (4, 2): FlightMode.TAKEOFF,
    (4, 3): FlightMode.HOLD,  # AUTO.LOITER
    (4, 4): FlightMode.MISSION,
    (4, 5): FlightMode.RTL,
    (4, 6): FlightMode.LAND,
    (5, 0): FlightMode.MANUAL,  # ACRO
    (6, 0): FlightMode.OFFBOARD,
    (7, 0): FlightMode.STABILIZE,
}
_PX4_MODE_NUMBERS: dict[str, tuple[int, int]] = {
    FlightMode.MANUAL: (1, 0),
    FlightMode.ALTCTL: (2, 0),
    FlightMode.POSCTL: (3, 0),
    FlightMode.HOLD: (4, 3),
    FlightMode.TAKEOFF: (4, 2),
    FlightMode.MISSION: (4, 4),
    FlightMode.RTL: (4, 5),
    FlightMode.LAND: (4, 6),
    FlightMode.OFFBOARD: (6, 0),
    FlightMode.STABILIZE: (7, 0),
}
# ArduCopter custom_mode numbers
_COPTER_MODES: dict[int, str] = {
    0: FlightMode.STABILIZE,
    1: FlightMode.MANUAL,  # ACRO
    2: FlightMode.ALTCTL,  # ALT_HOLD
    3: FlightMode.MISSION,  # AUTO
    4: FlightMode.GUIDED,
    5: FlightMode.LOITER,
    6: FlightMode.RTL,
    9: FlightMode.LAND,
    16: FlightMode.POSCTL,  # POSHOLD
    17: FlightMode.BRAKE,
}
_COPTER_MODE_NUMBERS: dict[str, int] = {
    FlightMode.STABILIZE: 0,
    FlightMode.ALTCTL: 2,
    FlightMode.MISSION: 3,
    FlightMode.GUIDED: 4,
    FlightMode.LOITER: 5,
    FlightMode.RTL: 6,
    FlightMode.LAND: 9,
    FlightMode.POSCTL: 16,
    FlightMode.BRAKE: 17,
}


def decode_mode(autopilot: str, base_mode: int, custom_mode: int) -> str:
    """FlightMode name of a HEARTBEAT's (base_mode, custom_mode) for `autopilot`."""
    if not base_mode & MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
        return FlightMode.UNKNOWN
    if autopilot == "px4":
        main, sub = (custom_mode >> 16) & 0xFF, (custom_mode >> 24) & 0xFF
        return _PX4_MODES.get((main, sub if main == 4 else 0), FlightMode.UNKNOWN)
    return _COPTER_MODES.get(custom_mode, FlightMode.UNKNOWN)


def px4_mode_numbers(mode: str) -> tuple[int, int]:
    """(main_mode, sub_mode) of a FlightMode for PX4's MAV_CMD_DO_SET_MODE params 2 and 3."""
    if mode not in _PX4_MODE_NUMBERS:
        raise ConfigError(f"mode={mode!r} is not a PX4 mode; allowed {sorted(_PX4_MODE_NUMBERS)}")
    return _PX4_MODE_NUMBERS[mode]


def copter_mode_number(mode: str) -> int:
    """ArduCopter custom_mode number of a FlightMode."""
    if mode not in _COPTER_MODE_NUMBERS:
        raise ConfigError(f"mode={mode!r} is not an ArduCopter mode; allowed {sorted(_COPTER_MODE_NUMBERS)}")
    return _COPTER_MODE_NUMBERS[mode]


# --- the backend seam -----------------------------------------------------------------------------------------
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


# --- events and stats -----------------------------------------------------------------------------------------
@dataclass
class LinkEvents:
    """Events the application can wait on. `link_lost` is set while no HEARTBEAT arrives (cleared on its return)."""

    pilot_takeover: threading.Event = field(default_factory=threading.Event)
    link_lost: threading.Event = field(default_factory=threading.Event)
    command_rejected: threading.Event = field(default_factory=threading.Event)


class _Phase:
    IDLE = "idle"  # not streaming
    PRIMING = "priming"  # streaming, follow mode requested or about to be
    FOLLOWING = "following"  # streaming, the vehicle confirmed the follow mode
    STOPPING = "stopping"  # we asked for another mode; mode changes are ours
    TAKEN_OVER = "taken_over"  # the pilot (or a failsafe) left the follow mode: never stream again by ourselves


_STREAMING = (_Phase.PRIMING, _Phase.FOLLOWING, _Phase.STOPPING)  # phases in which setpoints are sent


# --- the link -------------------------------------------------------------------------------------------------
class FlightLink:
    """Backend-independent link: owns the setpoint sender thread, the policy and the safe stop.

    Threads: the sender (fixed rate, also watches heartbeats for link loss) and the backend's receive thread,
    which calls `on_heartbeat` / `on_state`. Pass `start_threads=False` and call `tick()` to drive it by hand
    (unit tests with a fake clock).
    """

    def __init__(
        self,
        backend: LinkBackend,
        config: LinkConfig | None = None,
        *,
        clock: Callable[[], float] = time.monotonic,
        start_threads: bool = True,
    ) -> None:
        self.config = config or LinkConfig()
        self._backend = backend
        self._clock = clock
        self.events = LinkEvents()
        self.history = StateHistory(max_age_s=self.config.history_s, max_len=max(100, int(self.config.history_s * 200)))
        self._lock = threading.RLock()
        self._phase = _Phase.IDLE
        self._latest_cmd: VelocityBodyCmd = ZERO_CMD
        self._latest_cmd_time_s: float = -math.inf
        self._decaying = False
        self._last_heartbeat_s: float | None = None
        self._last_mode: str = FlightMode.UNKNOWN
        self._mode_seen = threading.Condition(self._lock)
        self._takeover_mode: str | None = None
        self._library_stream_live = False
        self._closed = False
        # counters
        self._setpoints_sent = 0
        self._clamped = 0
        self._stale_decays = 0
        self._stale_ticks = 0
        self._send_errors = 0
        self._link_losses = 0
        self._link_lost_at_s = math.nan  # when link_lost was last set
        self._takeover_at_s = math.nan  # when the last pilot takeover was seen
        self._commands_rejected = 0
        self._last_send_time_s = math.nan
        self._last_sent_cmd: VelocityBodyCmd | None = None
        self._send_times: deque[float] = deque(maxlen=8192)
        self._stop_threads = threading.Event()
        self._wake = threading.Event()  # wakes the sender early (takeover: stop the library's re-send now)
        self._fresh_cmd = False  # send() stored a command the sender has not sent yet (send_on_new_command)
        self._sender: threading.Thread | None = None
        if start_threads:
            self._sender = threading.Thread(target=self._sender_loop, name="flightlink-sender", daemon=True)

    # -- lifecycle ---------------------------------------------------------------------------------------------
    def open(self) -> None:
        """Open the backend (waits for the first HEARTBEAT) and start the sender thread; `connect` calls this."""
        self._backend.open(self, self.config.connect_timeout_s)
        if self._sender is not None:
            self._sender.start()

    def __enter__(self) -> FlightLink:  # noqa: PYI034 - no typing_extensions dependency
        return self

    def __exit__(self, exc_type: object, exc: object, tb: object) -> None:
        self.close()

    def close(self) -> None:
        """Safe stop (zero velocity, then hold) if following, then release the backend. Idempotent, never raises."""
        with self._lock:
            if self._closed:
                return
        try:
            if self.following:
                self.stop_follow()
        except Exception:  # close runs in __exit__: raising here would hide the original error
            log.exception("safe stop on close failed")
        finally:
            with self._lock:
                self._closed = True
                self._phase = _Phase.IDLE if self._phase != _Phase.TAKEN_OVER else self._phase
            self._stop_threads.set()
            self._wake.set()
            if self._sender is not None and self._sender.is_alive() and self._sender is not threading.current_thread():
                self._sender.join(timeout=2.0)
            try:
                self._backend.stop_setpoints()
            except Exception as exc:  # noqa: BLE001 - close must not raise; the library's own error is logged
                log.warning("stopping the library's setpoint stream failed: %s", exc)
            try:
                self._backend.close()
            except Exception:  # as above
                log.exception("closing the %s backend failed", self._backend.name)

    # -- telemetry sink (backend thread) -----------------------------------------------------------------------
    def on_heartbeat(self, time_s: float, flight_mode: str) -> None:
        with self._lock:
            self._last_heartbeat_s = time_s
            self._last_mode = flight_mode
            if self.events.link_lost.is_set():
                log.warning("link regained: HEARTBEAT again (mode %s)", flight_mode)
                self.events.link_lost.clear()
            if self._phase == _Phase.FOLLOWING and flight_mode != self._backend.follow_mode:
                # Nothing more is sent from here on: the phase change is seen by the sender under this lock.
                self._phase = _Phase.TAKEN_OVER
                self._takeover_mode = flight_mode
                self._takeover_at_s = self._clock()
                self.events.pilot_takeover.set()
                log.warning("pilot takeover: mode changed to %s without our request; follow stopped", flight_mode)
                # The library's own re-send is stopped from the sender thread: this may be a library callback.
                self._library_stream_live = True
                self._wake.set()
            self._mode_seen.notify_all()

    def on_state(self, state: VehicleState) -> None:
        self.history.append(state)

    # -- sender ------------------------------------------------------------------------------------------------
    def _sender_loop(self) -> None:
        period_s = 1.0 / self.config.setpoint_rate_hz
        min_gap_s = 1.0 / self.config.max_setpoint_rate_hz
        next_s = self._clock()
        failures = 0
        try:
            while not self._stop_threads.is_set():
                now = self._clock()
                try:
                    if now < next_s:
                        if self._wake.wait(next_s - now):
                            self._wake.clear()
                            now = self._clock()
                            with self._lock:
                                fresh, self._fresh_cmd = self._fresh_cmd, False
                                last = self._last_send_time_s
                            if fresh and (math.isnan(last) or now - last >= min_gap_s):
                                # a new command goes out now; the floor timer restarts from this send
                                self.tick(now)
                                failures = 0
                                next_s = now + period_s
                            else:
                                if fresh:  # too soon after the last send: it goes out at the cap's time
                                    next_s = min(next_s, last + min_gap_s)
                                self.tick(now, send=False)
                        continue
                    self.tick(now)
                    failures = 0
                except Exception:  # a bug here must not leave MAVSDK re-sending the last command for ever
                    failures += 1
                    log.exception("setpoint sender step failed (%d in a row)", failures)
                    if failures >= 10:
                        break
                next_s += period_s
                if now - next_s > period_s:  # fell behind (machine stalled): resynchronise instead of bursting
                    next_s = now + period_s
        finally:
            if not self._stop_threads.is_set():
                log.critical("setpoint sender stopped unexpectedly: stopping the stream")
                with self._lock:
                    if self._phase in _STREAMING:
                        self._phase = _Phase.IDLE
                try:
                    self._backend.stop_setpoints()
                except Exception as exc:  # noqa: BLE001 - last resort; logged
                    log.error("could not stop the library's setpoint stream: %s", exc)

    def tick(self, now_s: float, send: bool = True) -> VelocityBodyCmd | None:
        """One sender step at `now_s`: check link loss, then send the current setpoint if streaming.

        Returns the setpoint sent, or None when nothing was sent. `send=False` only does the housekeeping.
        """
        self._check_link(now_s)
        with self._lock:
            if self._phase not in _STREAMING:
                stop_library = self._library_stream_live
                self._library_stream_live = False
            else:
                stop_library = False
        if stop_library:
            try:
                self._backend.stop_setpoints()
            except Exception as exc:  # noqa: BLE001 - the library error is logged; nothing else to do here
                log.error("could not stop the library's setpoint stream: %s", exc)
            return None
        if not send:
            return None
        with self._lock:
            if self._phase not in _STREAMING:
                return None
            if now_s - self._latest_cmd_time_s > self.config.command_timeout_s:
                cmd = ZERO_CMD
                self._stale_ticks += 1
                if not self._decaying and self._latest_cmd_time_s > -math.inf and not self._latest_cmd.is_zero():
                    self._stale_decays += 1
                    log.warning(
                        "command older than %.2f s: decaying to zero velocity", self.config.command_timeout_s
                    )
                self._decaying = True
            else:
                cmd = self._latest_cmd
            # Sent under the lock so a takeover seen by the receive thread cannot interleave with a send.
            try:
                self._backend.send_setpoint(cmd)
            except Exception as exc:  # noqa: BLE001 - one failed send must not kill the stream; counted, logged
                self._send_errors += 1
                if self._send_errors in (1, 10, 100) or self._send_errors % 1000 == 0:
                    log.error("setpoint send failed (%d so far): %s", self._send_errors, exc)
                return None
            self._setpoints_sent += 1
            self._last_sent_cmd = cmd
            self._last_send_time_s = now_s
            self._send_times.append(now_s)
            return cmd

    def _check_link(self, now_s: float) -> None:
        with self._lock:
            last = self._last_heartbeat_s
            if last is None or self.events.link_lost.is_set():
                return
            if now_s - last > self.config.link_loss_s:
                self._link_losses += 1
                self._link_lost_at_s = now_s
                self.events.link_lost.set()
                log.error("link lost: no HEARTBEAT for %.2f s (limit %.2f s)", now_s - last, self.config.link_loss_s)

    # -- public API --------------------------------------------------------------------------------------------
    @property
    def autopilot(self) -> str:
        return self._backend.autopilot

    @property
    def backend_name(self) -> str:
        return self._backend.name

    @property
    def following(self) -> bool:
        """True while we stream setpoints in the follow mode (or are engaging it)."""
        with self._lock:
            return self._phase in (_Phase.PRIMING, _Phase.FOLLOWING)

    def send(self, cmd: VelocityBodyCmd) -> None:
        """Store `cmd` as the latest command (clamped to the limits); the sender thread streams it, at once
        when `send_on_new_command` (never faster than max_setpoint_rate_hz), else at its next tick."""
        clamped, changed = clamp_command(cmd, self.config)
        with self._lock:
            if changed:
                self._clamped += 1
                log.debug("command clamped: %s -> %s", cmd, clamped)
            self._latest_cmd = clamped
            self._latest_cmd_time_s = self._clock()
            self._decaying = False
            wake = self.config.send_on_new_command and self._phase in _STREAMING
            if wake:
                self._fresh_cmd = True
        if wake:
            self._wake.set()

    def state(self) -> VehicleState:
        """The latest telemetry snapshot (all-NaN before the first one arrives)."""
        latest = self.history.latest()
        return latest if latest is not None else VehicleState(time_s=self._clock())

    def wait_ready(self, timeout_s: float = 30.0) -> None:
        """Wait for heartbeat, position estimate and home; LinkTimeout names what is still missing."""
        deadline = self._clock() + timeout_s
        progress = ConnectProgress(f"the vehicle ({self._backend.name}/{self._backend.autopilot}) to be ready",
                                   timeout_s, "GPS fix, position estimate and home take a while after boot "
                                   "(ArduPilot SITL about 35 s)", self._clock)
        while True:
            ready = self._backend.readiness()
            missing = [name for name, ok in ready.items() if not ok]
            if not missing:
                return
            progress.tick("missing " + ", ".join(missing))
            if self._clock() >= deadline:
                raise LinkTimeout(
                    f"vehicle not ready after {timeout_s:.1f} s: still missing {', '.join(missing)}"
                    f" ({self._backend.name}/{self._backend.autopilot})"
                )
            time.sleep(0.05)

    def _wait_mode(self, wanted: str, timeout_s: float) -> bool:
        deadline = self._clock() + timeout_s
        with self._lock:
            while self._last_mode != wanted:
                remaining = deadline - self._clock()
                if remaining <= 0 or self._phase == _Phase.TAKEN_OVER:
                    return self._last_mode == wanted
                self._mode_seen.wait(min(remaining, 0.1))
            return True

    def _command(self, what: str, fn: Callable[[], None]) -> None:
        try:
            fn()
        except CommandRejected:
            with self._lock:
                self._commands_rejected += 1
            self.events.command_rejected.set()
            raise

    def arm_and_takeoff(self, alt_m: float, timeout_s: float = 60.0) -> None:
        """Arm and climb to `alt_m` above home (simulator and bench use; pilots do this themselves in the field).

        ArduPilot arms in GUIDED only once the EKF uses GPS: that is waited for, with a LinkTimeout naming it.
        """
        _check_range("arm_and_takeoff.alt_m", alt_m, 0.5, 500.0)
        deadline = self._clock() + timeout_s
        while True:
            missing = [name for name, ok in self._backend.readiness().items() if not ok]
            if not self._backend.ekf_uses_gps():
                missing.append("EKF using GPS (EKF_STATUS_REPORT absolute horizontal position or an 'is using GPS' "
                               "message; ArduPilot refuses to arm in GUIDED before)")
            if not missing:
                break
            if self._clock() >= deadline:
                raise LinkTimeout(f"arm_and_takeoff: after {timeout_s:.1f} s still missing {', '.join(missing)}")
            time.sleep(0.1)
        if not self.state().armed:
            self._command("arm", self._backend.arm)
        self._command("takeoff", lambda: self._backend.takeoff(alt_m))
        reached_m = alt_m - max(0.3, 0.05 * alt_m)
        while True:
            st = self.state()
            if math.isfinite(st.relative_alt_m) and st.relative_alt_m >= reached_m:
                log.info("take-off done: %.1f m above home", st.relative_alt_m)
                return
            if self._clock() >= deadline:
                raise LinkTimeout(
                    f"take-off to {alt_m:.1f} m not reached after {timeout_s:.1f} s "
                    f"(relative altitude {st.relative_alt_m:.1f} m, mode {st.flight_mode})"
                )
            time.sleep(0.05)

    def start_follow(self) -> None:
        """Engage follow: stream setpoints first, then switch to OFFBOARD (PX4) or GUIDED (ArduPilot).

        Requires an armed vehicle in the air. Raises CommandRejected (carrying the autopilot's answer) on refusal.
        Follow is never re-engaged after a pilot takeover unless the application calls this again.
        """
        st = self.state()
        if not (st.armed and st.in_air):
            self.events.command_rejected.set()
            raise CommandRejected(
                "start_follow", "NOT_IN_AIR", f"the vehicle must be armed and in the air (armed={st.armed}, "
                f"in_air={st.in_air})"
            )
        if self.events.link_lost.is_set():
            raise LinkLost("start_follow: no HEARTBEAT from the vehicle")
        with self._lock:
            if self._phase == _Phase.FOLLOWING:
                return
            self._phase = _Phase.PRIMING
            self._takeover_mode = None
            self.events.pilot_takeover.clear()
            # A command stored before engaging is not flown: start from hover.
            self._latest_cmd, self._latest_cmd_time_s, self._decaying = ZERO_CMD, -math.inf, False
            sent_before = self._setpoints_sent
        follow_mode = self._backend.follow_mode
        try:
            # PX4 refuses OFFBOARD without a setpoint stream, MAVSDK refuses to start without one; ArduPilot
            # ignores setpoints outside GUIDED, so streaming first is right for both.
            self._wait_primed(sent_before)
            self._command(f"set {follow_mode}", lambda: self._backend.set_mode(follow_mode))
            if not self._wait_mode(follow_mode, self.config.mode_change_timeout_s):
                raise LinkTimeout(
                    f"start_follow: the vehicle accepted {follow_mode} but its HEARTBEAT still shows "
                    f"{self._last_mode} after {self.config.mode_change_timeout_s:.1f} s"
                )
        except BaseException:
            with self._lock:
                if self._phase == _Phase.PRIMING:
                    self._phase = _Phase.IDLE
            try:
                self._backend.stop_setpoints()
            except Exception as exc:  # noqa: BLE001 - the original error is the one to raise
                log.warning("stopping the library's setpoint stream failed: %s", exc)
            raise
        with self._lock:
            if self._phase == _Phase.PRIMING:
                self._phase = _Phase.FOLLOWING
                log.info("following in %s (%s/%s)", follow_mode, self._backend.name, self._backend.autopilot)

    def _wait_primed(self, sent_before: int) -> None:
        need = self.config.prime_setpoints
        deadline = self._clock() + max(2.0, 4.0 * need / self.config.setpoint_rate_hz)
        while True:
            with self._lock:
                if self._setpoints_sent - sent_before >= need:
                    return
            if self._sender is None or not self._sender.is_alive():
                self.tick(self._clock())  # hand-driven link (tests): prime inline
                continue
            if self._clock() >= deadline:
                raise LinkTimeout(f"start_follow: fewer than {need} setpoints could be sent before OFFBOARD")
            time.sleep(0.5 / self.config.setpoint_rate_hz)

    def stop_follow(self) -> None:
        """Zero velocity, then hold (PX4 HOLD; ArduPilot BRAKE or LOITER). No-op when not following or after a
        pilot takeover (the pilot has the vehicle; we never override their mode)."""
        with self._lock:
            if self._phase not in (_Phase.PRIMING, _Phase.FOLLOWING):
                log.info("stop_follow: not following (%s); nothing to do", self._phase)
                return
        self._leave_follow(self._hold_mode(), "stop_follow", override_pilot=False)

    def _hold_mode(self) -> str:
        return FlightMode.HOLD if self._backend.autopilot == "px4" else self.config.ardupilot_hold_mode

    def _leave_follow(self, mode: str, why: str, override_pilot: bool) -> None:
        with self._lock:
            if self._phase == _Phase.TAKEN_OVER and not override_pilot:
                log.info("%s: the pilot has control; no mode change sent", why)
                return
            was_streaming = self._phase in (_Phase.PRIMING, _Phase.FOLLOWING)
            self._phase = _Phase.STOPPING if was_streaming else _Phase.IDLE
            self._latest_cmd, self._latest_cmd_time_s = ZERO_CMD, self._clock()
        try:
            if was_streaming:
                # A couple of zero setpoints first, so the vehicle brakes even if the mode change is slow.
                for _ in range(2):
                    self.tick(self._clock())
            self._command(f"set {mode}", lambda: self._backend.set_mode(mode))
            if not self._wait_mode(mode, self.config.mode_change_timeout_s):
                log.warning("%s: %s accepted but the HEARTBEAT shows %s", why, mode, self._last_mode)
        finally:
            with self._lock:
                if self._phase == _Phase.STOPPING:
                    self._phase = _Phase.IDLE
            try:
                self._backend.stop_setpoints()
            except Exception as exc:  # noqa: BLE001 - logged; the mode change above is what matters
                log.warning("stopping the library's setpoint stream failed: %s", exc)
        log.info("%s: %s", why, mode)

    def request_action(self, action: str) -> None:
        """Operator action: "hold", "rtl" or "land". Leaves follow first (zero velocity), then changes mode.

        An explicit operator request is sent even after a pilot takeover. CommandRejected on refusal.
        """
        modes = {"hold": self._hold_mode(), "rtl": FlightMode.RTL, "land": FlightMode.LAND}
        if action not in modes:
            raise ConfigError(f"request_action: action={action!r} is not allowed; allowed {sorted(modes)}")
        self._leave_follow(modes[action], f"request_action({action})", override_pilot=True)

    def read_params(self, names: list[str], timeout_s: float = 5.0) -> dict[str, float | None]:
        """The autopilot's values of these parameters (None: not answered); {} for a backend that cannot read."""
        reader = getattr(self._backend, "read_params", None)
        if reader is None:
            return {}
        return reader(list(names), timeout_s)

    def stats(self) -> dict[str, Any]:
        """Counters of the sender: setpoints_sent, clamped, stale_decays, last_send_time_s, rate_hz, link_lost_at_s..."""
        with self._lock:
            times = list(self._send_times)
            now = self._clock()
            recent = [t for t in times if now - t <= 2.0]
            rate_hz = (len(recent) - 1) / (recent[-1] - recent[0]) if len(recent) >= 2 and recent[-1] > recent[0] else 0.0
            return {
                "backend": self._backend.name,
                "autopilot": self._backend.autopilot,
                "phase": self._phase,
                "following": self._phase in (_Phase.PRIMING, _Phase.FOLLOWING),
                "setpoints_sent": self._setpoints_sent,
                "clamped": self._clamped,
                "stale_decays": self._stale_decays,
                "stale_ticks": self._stale_ticks,
                "send_errors": self._send_errors,
                "link_losses": self._link_losses,
                "commands_rejected": self._commands_rejected,
                "last_send_time_s": self._last_send_time_s,
                # the setpoint last handed to the backend, as a plain dict (None: none yet)
                "last_sent_cmd": None if self._last_sent_cmd is None else dataclasses.asdict(self._last_sent_cmd),
                "last_heartbeat_s": self._last_heartbeat_s,
                "link_lost_at_s": self._link_lost_at_s,
                "flight_mode": self._last_mode,
                "takeover_mode": self._takeover_mode,
                "takeover_at_s": self._takeover_at_s,
                "rate_hz": rate_hz,
                "setpoint_rate_hz": self.config.setpoint_rate_hz,
            }

    def send_times(self) -> list[float]:
        """Clock times of the most recent setpoint transmissions (for benchmarks)."""
        with self._lock:
            return list(self._send_times)


# --- connect --------------------------------------------------------------------------------------------------
def make_backend(endpoint: Endpoint, autopilot: str, backend: str, config: LinkConfig) -> LinkBackend:
    """Construct (not open) the backend for `autopilot` through `backend`."""
    if backend == "mavsdk":
        from flight.mavsdk_link import MavsdkBackend

        return MavsdkBackend(endpoint, autopilot, config)
    from flight.mavlink_link import PymavlinkBackend

    return PymavlinkBackend(endpoint, autopilot, config)


def connect(
    url: str,
    autopilot: str = "px4",
    backend: str | None = None,
    config: LinkConfig | None = None,
    **limits: Any,
) -> FlightLink:
    """Open a link to the autopilot at `url` and wait for its first HEARTBEAT.

    backend defaults to "mavsdk" for PX4 and "pymavlink" for ArduPilot; pymavlink also drives PX4. `limits`
    override LinkConfig fields (e.g. `max_forward_m_s=3.0`). Raises BadUrl, ConfigError or LinkTimeout.
    """
    if autopilot not in AUTOPILOTS:
        raise ConfigError(f"link.autopilot={autopilot!r} is not allowed; allowed {list(AUTOPILOTS)}")
    backend = backend or DEFAULT_BACKEND[autopilot]
    if backend not in BACKENDS:
        raise ConfigError(f"link.backend={backend!r} is not allowed; allowed {list(BACKENDS)}")
    cfg = (config or LinkConfig()).with_overrides(**limits) if limits else (config or LinkConfig())
    endpoint = parse_url(url)
    if backend == "mavsdk" and autopilot == "ardupilot" and cfg.ardupilot_hold_mode == "LOITER":
        raise ConfigError(
            "link.ardupilot_hold_mode='LOITER' is not available through mavsdk (its hold is BRAKE); "
            "allowed with backend 'mavsdk': 'BRAKE'; or use backend 'pymavlink'"
        )
    link = FlightLink(make_backend(endpoint, autopilot, backend, cfg), cfg)
    try:
        link.open()
    except BaseException:
        link.close()
        raise
    log.info("connected to %s through %s at %s", autopilot, backend, url)
    return link
