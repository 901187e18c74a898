"""The simulated autopilot: a kinematic multicopter behind a MAVLink endpoint with a PX4 or ArduPilot personality.

One loop thread owns the vehicle, the modes and the telemetry schedule; socket threads only parse and enqueue.
Simulated time runs `speedup` x wall time; every autopilot timer and telemetry rate is in simulated time.
"""

from __future__ import annotations

import heapq
import itertools
import logging
import math
import queue
import threading
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field, replace
from typing import NamedTuple

from pymavlink.dialects.v20 import ardupilotmega as mav
from typing_extensions import Self

from flight.sim import control, telemetry
from flight.sim.faults import NetworkFaults, ScheduledFault
from flight.sim.params import ParamStore
from flight.sim.personality import (
    AP_DATA_STREAM_GROUPS,
    AP_STREAM_GROUP_MESSAGES,
    ARDUPILOT,
    AUTOPILOTS,
    GUIDED,
    HOLD,
    LAND,
    MISSION,
    OFFBOARD,
    PX4,
    RTL,
    TAKEOFF,
    ModeSpec,
    Personality,
    personality,
    px4_custom_mode,
)
from flight.sim.transport import (
    Peer,
    PtyEndpoint,
    TcpClientEndpoint,
    TcpEndpoint,
    UdpEndpoint,
    parse_address,
)

Endpoint = UdpEndpoint | TcpEndpoint | TcpClientEndpoint | PtyEndpoint
from flight.sim.vehicle import (
    VehicleParams,
    VehicleTruth,
    VelocityTarget,
    battery_voltage_v,
    reported_vd_m_s,
    step,
    vehicle_params_for,
)
from flight.types import ConfigError

log = logging.getLogger(__name__)

# MAV_RESULT shorthands
ACCEPTED = mav.MAV_RESULT_ACCEPTED
TEMP_REJECTED = mav.MAV_RESULT_TEMPORARILY_REJECTED
DENIED = mav.MAV_RESULT_DENIED
UNSUPPORTED = mav.MAV_RESULT_UNSUPPORTED
FAILED = mav.MAV_RESULT_FAILED


_LAND_DETECT_S = 1.0  # time on the ground before the land detector says "landed"
_HOLD_CAPTURE_SPEED_M_S = 0.3  # hold modes brake first, then hold where the vehicle stopped
_AUTO_BEHAVIOURS = (TAKEOFF, LAND, RTL, MISSION, OFFBOARD, GUIDED)
_MANUAL_INPUT_MODES = (
    "MANUAL",
    "ACRO",
    "STABILIZED",
    "STABILIZE",
    "ALT_HOLD",
    "ALTCTL",
    "POSCTL",
    "POSHOLD",
    "LOITER",
)
_FLYING_ALT_M = 0.5  # ArduCopter's land_complete clears once a take-off has really left the ground


@dataclass(frozen=True)
class SimConfig:
    """How to run the simulated autopilot. Times are simulated seconds from start()."""

    autopilot: str = PX4  # "px4" or "ardupilot"
    listen: tuple[str, ...] = (
        "udp:127.0.0.1:0",
    )  # udp:HOST:PORT / tcp:HOST:PORT, loopback, port 0 = ephemeral
    gcs_out: tuple[
        str, ...
    ] = ()  # udp:127.0.0.1:PORT targets that get telemetry pushed unasked (QGC on 14550)
    speedup: float = 1.0  # simulated seconds per wall second, 0.1..100
    boot_delay_s: float = 1.2  # first HEARTBEAT after this long
    ekf_gps_delay_s: float | None = (
        None  # estimator uses GPS (arming in position modes allowed) after this; None = PX4 3 s, ArduPilot 35 s
    )
    gps_fix_delay_s: float = 2.0  # GPS 3D fix after this (capped at ekf_gps_delay_s)
    home_lat_deg: float = 47.397742
    home_lon_deg: float = 8.545594
    home_alt_m: float = 488.0  # AMSL
    vehicle: VehicleParams | None = None  # None = the personality's fitted vehicle (flight.sim.vehicle)
    seed: int = 0  # packet-loss random stream
    physics_dt_s: float = 0.01  # kinematic step, simulated seconds
    system_id: int = 1
    params: dict[str, float] = field(
        default_factory=dict
    )  # overrides of the personality's parameter defaults
    faults: tuple[ScheduledFault, ...] = ()  # applied when the simulated time reaches each one's at_s

    def __post_init__(self) -> None:
        if self.autopilot not in AUTOPILOTS:
            raise ConfigError(
                f"autopilot={self.autopilot!r} is not supported; allowed: {', '.join(AUTOPILOTS)}"
            )
        for key in ("listen", "gcs_out", "faults"):
            value = getattr(self, key)
            if isinstance(value, str):
                value = (value,)
            object.__setattr__(self, key, tuple(value))
        if self.vehicle is None:
            object.__setattr__(self, "vehicle", vehicle_params_for(self.autopilot))
        if not self.listen:
            raise ConfigError("listen=() is empty; give at least one udp:HOST:PORT or tcp:HOST:PORT")
        for text in self.listen:
            parse_address(text, "listen")
        for text in self.gcs_out:
            addr = parse_address(text, "gcs_out")
            if addr.kind != "udp" or addr.port == 0:
                raise ConfigError(
                    f"gcs_out={text!r}: must be udp:127.0.0.1:PORT with a fixed port (e.g. 14550)"
                )
        ranges = {
            "speedup": (0.1, 100.0),
            "boot_delay_s": (0.0, 60.0),
            "gps_fix_delay_s": (0.0, 600.0),
            "home_lat_deg": (-89.0, 89.0),
            "home_lon_deg": (-180.0, 180.0),
            "home_alt_m": (-500.0, 9000.0),
            "physics_dt_s": (0.001, 0.05),
            "system_id": (1, 255),
        }
        if self.ekf_gps_delay_s is not None:
            ranges["ekf_gps_delay_s"] = (0.0, 600.0)
        for key, (lo, hi) in ranges.items():
            value = getattr(self, key)
            if not (isinstance(value, (int, float)) and math.isfinite(value) and lo <= value <= hi):
                raise ConfigError(f"sim.{key}={value!r} is out of range; allowed {lo}..{hi}")
        specs = {p.name for p in personality(self.autopilot).params}
        for name, value in self.params.items():
            if name not in specs:
                raise ConfigError(
                    f"sim.params: {name!r} is not a {self.autopilot} parameter of the simulator"
                )
            if not (isinstance(value, (int, float)) and math.isfinite(value)):
                raise ConfigError(f"sim.params.{name}={value!r} is not a finite number")

    @property
    def resolved_ekf_gps_delay_s(self) -> float:
        if self.ekf_gps_delay_s is not None:
            return float(self.ekf_gps_delay_s)
        return 3.0 if self.autopilot == PX4 else 35.0


class SetpointRecord(NamedTuple):
    """A received SET_POSITION_TARGET_* message: when it arrived and what it said."""

    sim_time_s: float
    wall_time_s: float  # time.monotonic() when the autopilot processed it
    frame: int  # MAV_FRAME_*
    fields: (
        dict  # type_mask and the fields not ignored by it (x, y, z, vx, vy, vz, yaw, yaw_rate, lat, lon, alt)
    )


class _Link:
    """One peer with its own MAVLink encoder (sequence numbers), parser and telemetry schedule."""

    def __init__(self, peer: Peer, owner: SimAutopilot, system_id: int) -> None:
        self.peer = peer
        self.encoder = mav.MAVLink(self, srcSystem=system_id, srcComponent=mav.MAV_COMP_ID_AUTOPILOT1)
        self.parser = mav.MAVLink(None, srcSystem=system_id, srcComponent=mav.MAV_COMP_ID_AUTOPILOT1)
        self.parser.robust_parsing = True
        self.owner = owner
        self.intervals_s: dict[int, float] = {}  # message id -> interval in simulated seconds
        self.next_due_s: dict[int, float] = {}
        self.explicit: set[int] = set()  # set by SET_MESSAGE_INTERVAL / REQUEST_DATA_STREAM for this link

    def write(self, data: bytes) -> None:  # the encoder's "file"
        self.owner._emit(self.peer, bytes(data))

    def set_interval(self, msg_id: int, interval_s: float | None, now_s: float) -> None:
        if interval_s is None or interval_s <= 0:
            self.intervals_s.pop(msg_id, None)
            self.next_due_s.pop(msg_id, None)
            return
        self.intervals_s[msg_id] = interval_s
        self.next_due_s[msg_id] = min(self.next_due_s.get(msg_id, now_s), now_s + interval_s)


class SimAutopilot:
    """A simulated PX4 or ArduCopter on loopback. Thread-safe; use as a context manager or start()/stop()."""

    def __init__(self, config: SimConfig | None = None) -> None:
        self.config = config or SimConfig()
        self.personality: Personality = personality(self.config.autopilot)
        self._p = self.personality
        self.params = ParamStore(self._p.params, bytewise=self._p.param_bytewise)
        for name, value in self.config.params.items():
            self.params.set(name, value)
        self.faults = NetworkFaults(seed=self.config.seed)
        self._lock = threading.RLock()
        self._changed = threading.Condition(self._lock)
        self._inbox: queue.Queue = queue.Queue()
        self._pending_in: list = []  # heap of (deliver_wall_s, n, link, msg)
        self._pending_out: list = []  # heap of (deliver_wall_s, n, peer, data)
        self._counter = itertools.count()
        self._endpoints: list[UdpEndpoint | TcpEndpoint] = []
        self._links: dict[str, _Link] = {}
        self._thread: threading.Thread | None = None
        self._stop = threading.Event()
        self._listeners: list[Callable[[VehicleTruth], None]] = []
        self._setpoints: deque[SetpointRecord] = deque(maxlen=200_000)
        self._reject_next: list[int | None] = []
        self._scheduled = sorted(self.config.faults, key=lambda f: f.at_s)
        self.endpoints: dict[str, tuple[str, int]] = {}
        self.gcs_endpoints: list[tuple[str, int]] = []
        self.commands_received: deque[tuple[float, int, int]] = deque(
            maxlen=10_000
        )  # (sim_time_s, MAV_CMD, MAV_RESULT)

        self._truth = VehicleTruth(yaw_deg=0.0)
        self._sim_time_s = 0.0
        self._mode: ModeSpec = self._p.mode(self._p.initial_mode)
        self._booted = False
        self._gps_fix = False
        self._position_valid = False
        self._home_valid = False
        self._hold_point: tuple[float, float, float] | None = None
        self._takeoff_down_m: float | None = None
        self._takeoff_started_s = 0.0
        self._rtl_phase = ""
        self._rtl_climb_point: tuple[float, float] | None = None
        self._target: control.Target | None = None
        self._last_setpoint_s = -math.inf  # simulated time of the last valid offboard/guided setpoint
        self._guided_timed_out = False
        self._ground_time_s = 0.0
        self._airborne_since_arm = False
        self._flying = False  # has climbed clear of the ground since the last touch-down
        self._consumed_mah = 0.0
        self._energy_j = 0.0
        self._battery_warned = 0
        self._warned_frames: set[int] = set()
        self._wall0 = 0.0
        self._sim0 = 0.0

    # --- lifecycle ------------------------------------------------------------------------------------------
    def start(self) -> SimAutopilot:
        """Bind the sockets and start the loop; returns once every socket is bound."""
        if self._thread is not None:
            return self
        try:
            for text in self.config.listen:
                addr = parse_address(text, "listen")
                if addr.kind == "udp":
                    ep: Endpoint = UdpEndpoint(addr.host, addr.port, self._on_data, self._on_peer)
                elif addr.kind == "tcpout":
                    ep = TcpClientEndpoint(addr.host, addr.port, self._on_data, self._on_peer, self._on_gone)
                elif addr.kind == "pty":
                    ep = PtyEndpoint(self._on_data, self._on_peer, self._on_gone)
                else:
                    ep = TcpEndpoint(addr.host, addr.port, self._on_data, self._on_peer, self._on_gone)
                self._endpoints.append(ep)
                self.endpoints.setdefault(ep.kind, tuple(ep.address))
            for text in self.config.gcs_out:
                addr = parse_address(text, "gcs_out")
                ep = UdpEndpoint(
                    "127.0.0.1", 0, self._on_data, self._on_peer, push_to=[(addr.host, addr.port)]
                )
                self._endpoints.append(ep)
                self.gcs_endpoints.append((addr.host, addr.port))
        except OSError:
            for ep in self._endpoints:
                ep.stop()
            self._endpoints.clear()
            raise
        self._wall0 = time.monotonic()
        self._sim0 = 0.0
        for ep in self._endpoints:
            ep.start()
        self._thread = threading.Thread(target=self._run, name=f"sim-{self._p.name}", daemon=True)
        self._thread.start()
        log.info(
            "simulated %s listening on %s (speed-up %.3g)", self._p.name, self.endpoints, self.config.speedup
        )
        log.info(
            "resolved sim config: %s (ekf_gps_delay_s=%.1f)",
            self.config,
            self.config.resolved_ekf_gps_delay_s,
        )
        return self

    def stop(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=5.0)
        for ep in self._endpoints:
            ep.stop()
        self._endpoints.clear()

    def __enter__(self) -> Self:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.stop()

    def url(self, backend: str = "mavsdk", transport: str | None = None, baud: int = 57600) -> str:
        """The connection URL a client uses: mavsdk 'udpout://H:P' / 'tcpout://H:P', pymavlink 'udpout:H:P' / 'tcp:H:P';
        for the pty (transport "serial"), mavsdk 'serial:///dev/pts/N:BAUD', pymavlink '/dev/pts/N,BAUD'."""
        if transport is None:
            transport = "udp" if "udp" in self.endpoints else "tcp"
        if transport not in self.endpoints or transport == "tcpout":
            raise ConfigError(
                f"transport={transport!r} is not listening; listening: {', '.join(self.endpoints) or 'none'}"
            )
        host, port = self.endpoints[transport]
        if transport == "serial":
            return f"serial://{host}:{baud}" if backend == "mavsdk" else f"{host},{baud}"
        if backend == "mavsdk":
            return f"{'udpout' if transport == 'udp' else 'tcpout'}://{host}:{port}"
        if backend == "pymavlink":
            return f"{'udpout' if transport == 'udp' else 'tcp'}:{host}:{port}"
        raise ConfigError(f"backend={backend!r} is unknown; allowed: mavsdk, pymavlink")

    # --- observation ----------------------------------------------------------------------------------------
    def truth(self) -> VehicleTruth:
        with self._lock:
            return self._truth

    @property
    def mode(self) -> str:
        """The flight mode as a neutral name (flight.types.FlightMode)."""
        with self._lock:
            return self._mode.neutral

    @property
    def autopilot_mode(self) -> str:
        """The flight mode as the autopilot names it (e.g. 'AUTO.LOITER', 'GUIDED')."""
        with self._lock:
            return self._mode.name

    @property
    def armed(self) -> bool:
        with self._lock:
            return self._truth.armed

    @property
    def sim_time_s(self) -> float:
        with self._lock:
            return self._sim_time_s

    @property
    def setpoints(self) -> list[SetpointRecord]:
        with self._lock:
            return list(self._setpoints)

    @property
    def position_valid(self) -> bool:
        with self._lock:
            return self._position_valid

    def add_step_listener(self, callback: Callable[[VehicleTruth], None]) -> None:
        """Called from the sim thread after every physics step with the new truth; must be quick."""
        with self._lock:
            self._listeners.append(callback)

    def wait_until(self, predicate: Callable[[SimAutopilot], bool], timeout_s: float) -> bool:
        """Block until predicate(sim) is true (checked after every loop pass); False after timeout_s wall seconds."""
        deadline = time.monotonic() + timeout_s
        with self._changed:
            while True:
                if predicate(self):
                    return True
                remaining = deadline - time.monotonic()
                if remaining <= 0:
                    return False
                self._changed.wait(min(remaining, 0.05))

    def wait_sim_time(self, sim_time_s: float, timeout_s: float) -> bool:
        return self.wait_until(lambda s: s._sim_time_s >= sim_time_s, timeout_s)

    # --- faults ---------------------------------------------------------------------------------------------
    def drop_link(self, duration_s: float | None) -> None:
        """Both directions silent for duration_s wall seconds (None = until restore_link())."""
        self.faults.drop_link(duration_s)
        log.info("fault: link dropped for %s", "ever" if duration_s is None else f"{duration_s:g} s")

    def pull_cable(self) -> None:
        """The serial cable pulled: the pty this autopilot serves ("pty" in listen) is closed on both sides."""
        ptys = [ep for ep in self._endpoints if isinstance(ep, PtyEndpoint)]
        if not ptys:
            raise ConfigError("pull_cable: no pty in listen; add 'pty' to SimConfig.listen")
        for ep in ptys:
            ep.hang_up()
        log.info("fault: serial cable pulled")

    def restore_link(self) -> None:
        self.faults.restore_link()

    def set_latency(self, latency_s: float) -> None:
        """Added one-way delay (wall seconds) on every packet in both directions."""
        self.faults.set_latency(latency_s)

    def set_packet_loss(self, frac: float) -> None:
        self.faults.set_packet_loss(frac)

    def set_battery(self, frac: float) -> None:
        if not (math.isfinite(frac) and 0.0 <= frac <= 1.0):
            raise ConfigError(f"battery frac={frac!r} is out of range; allowed 0..1")
        with self._lock:
            self._truth = replace(self._truth, battery_frac=float(frac))
            self._battery_warned = 0
            self._check_battery()

    def reject_next_command(self, command_id: int | None = None) -> None:
        """The next COMMAND_LONG/COMMAND_INT (of this MAV_CMD, or any) is answered MAV_RESULT_DENIED."""
        with self._lock:
            self._reject_next.append(command_id)

    def pilot_mode_change(self, mode_name: str) -> bool:
        """As if the pilot flipped the RC mode switch: no command, no ACK, only the new mode in HEARTBEAT.

        Accepts the autopilot's own name or a neutral one. Returns False when the autopilot refuses the mode
        (it then says why in a STATUSTEXT, as the real one does).
        """
        spec = self._p.resolve_mode_name(mode_name)
        with self._lock:
            refusal = self._mode_refusal(spec)
            if refusal:
                self._statustext(mav.MAV_SEVERITY_CRITICAL, refusal)
                return False
            log.info("fault: pilot switched mode to %s", spec.name)
            self._set_mode(spec)
            return True

    # --- socket side (other threads) ------------------------------------------------------------------------
    def _on_peer(self, peer: Peer) -> None:
        with self._lock:
            link = _Link(peer, self, self.config.system_id)
            self._links[peer.key] = link
            self._apply_default_rates(link)

    def _on_gone(self, peer: Peer) -> None:
        with self._lock:
            self._links.pop(peer.key, None)

    def _on_data(self, peer: Peer, data: bytes) -> None:
        link = self._links.get(peer.key)
        if link is None:
            return
        try:
            msgs = link.parser.parse_buffer(data) or []
        except mav.MAVError as exc:
            log.debug("bad MAVLink from %s: %s", peer.key, exc)
            return
        now = time.monotonic()
        for msg in msgs:
            if msg.get_type() == "BAD_DATA":
                continue
            delay = self.faults.admit()
            if delay is None:
                continue
            self._inbox.put((now + delay, link, msg))

    def _emit(self, peer: Peer, data: bytes) -> None:
        delay = self.faults.admit()
        if delay is None:
            return
        if delay <= 0.0:
            peer.send(data)
        else:
            heapq.heappush(self._pending_out, (time.monotonic() + delay, next(self._counter), peer, data))

    # --- the loop -------------------------------------------------------------------------------------------
    def _run(self) -> None:
        tick_wall_s = 0.01
        max_sim_per_pass_s = 0.5
        while not self._stop.is_set():
            now = time.monotonic()
            with self._lock:
                try:
                    self._pass(now, max_sim_per_pass_s)
                except Exception:
                    log.exception("simulated autopilot loop error")
                self._changed.notify_all()
                wake = now + tick_wall_s
                if self._pending_out:
                    wake = min(wake, self._pending_out[0][0])
                if self._pending_in:
                    wake = min(wake, self._pending_in[0][0])
            timeout = max(0.0, wake - time.monotonic())
            try:
                item = self._inbox.get(timeout=timeout)
            except queue.Empty:
                continue
            with self._lock:
                heapq.heappush(self._pending_in, (item[0], next(self._counter), item[1], item[2]))
                while True:
                    try:
                        item = self._inbox.get_nowait()
                    except queue.Empty:
                        break
                    heapq.heappush(self._pending_in, (item[0], next(self._counter), item[1], item[2]))

    def _pass(self, now: float, max_sim_per_pass_s: float) -> None:
        target_sim = self._sim0 + (now - self._wall0) * self.config.speedup
        if target_sim - self._sim_time_s > max_sim_per_pass_s:
            # The machine is too slow for this speed-up: let simulated time slip rather than jump.
            target_sim = self._sim_time_s + max_sim_per_pass_s
            self._sim0, self._wall0 = target_sim, now
        if self._booted:
            while self._pending_in and self._pending_in[0][0] <= now:
                _, _, link, msg = heapq.heappop(self._pending_in)
                if link.peer.alive:
                    self._handle(link, msg)
        else:
            self._pending_in = [item for item in self._pending_in if item[0] > now]
            heapq.heapify(self._pending_in)
        dt = self.config.physics_dt_s
        while self._sim_time_s + dt <= target_sim + 1e-9:
            self._step(dt)
        while self._pending_out and self._pending_out[0][0] <= now:
            _, _, peer, data = heapq.heappop(self._pending_out)
            peer.send(data)

    def _step(self, dt: float) -> None:
        t = self._sim_time_s + dt
        self._sim_time_s = t
        cfg = self.config
        if not self._booted and t >= cfg.boot_delay_s:
            self._boot()
        ekf_s = cfg.resolved_ekf_gps_delay_s
        if not self._gps_fix and t >= min(cfg.gps_fix_delay_s, ekf_s):
            self._gps_fix = True
            if self._p.name == ARDUPILOT:
                self._statustext(mav.MAV_SEVERITY_INFO, "GPS 1: detected u-blox at 230400 baud")
        if not self._position_valid and t >= ekf_s:
            self._on_ekf_uses_gps()
        while self._scheduled and self._scheduled[0].at_s <= t:
            self._apply_scheduled(self._scheduled.pop(0))

        self._failsafes(t)
        target = self._velocity_target()
        before = self._truth
        self._truth = step(before, target, cfg.vehicle, dt)
        self._account_battery(before, dt)
        self._after_step(dt)
        for cb in list(self._listeners):
            try:
                cb(self._truth)
            except Exception:
                log.exception("step listener failed; removed")
                self._listeners.remove(cb)
        if self._booted:
            self._send_due(t)

    # --- boot and estimator ---------------------------------------------------------------------------------
    def _boot(self) -> None:
        self._booted = True
        if self._p.name == ARDUPILOT:
            self._statustext(mav.MAV_SEVERITY_INFO, "ArduCopter V4.6.0 (followme sim)")
            self._statustext(mav.MAV_SEVERITY_INFO, "Frame: QUAD/X")
            self._statustext(mav.MAV_SEVERITY_INFO, "EKF3 IMU0 initialised")
        else:
            self._statustext(mav.MAV_SEVERITY_INFO, "[followme sim] PX4 v1.15.0, SIH quadrotor")
        log.info("%s booted at t=%.2f s", self._p.name, self._sim_time_s)

    def _on_ekf_uses_gps(self) -> None:
        self._position_valid = True
        self._home_valid = True
        if self._p.name == ARDUPILOT:
            self._statustext(mav.MAV_SEVERITY_INFO, "EKF3 IMU0 origin set")
            self._statustext(mav.MAV_SEVERITY_INFO, "EKF3 IMU0 is using GPS")
        else:
            self._statustext(mav.MAV_SEVERITY_INFO, "home set")
        home = telemetry.home_position(self._snapshot())
        if home is not None and self._booted:
            for link in list(self._links.values()):
                link.encoder.send(home)

    # --- telemetry ------------------------------------------------------------------------------------------
    def _base_mode(self) -> int:
        base = mav.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
        if self._truth.armed:
            base |= mav.MAV_MODE_FLAG_SAFETY_ARMED
        behaviour = self._mode.behaviour
        if self._mode.needs_position or behaviour != HOLD:
            base |= mav.MAV_MODE_FLAG_STABILIZE_ENABLED
        if behaviour in _AUTO_BEHAVIOURS or self._mode.name.startswith("AUTO."):
            base |= mav.MAV_MODE_FLAG_GUIDED_ENABLED | mav.MAV_MODE_FLAG_AUTO_ENABLED
        if self._mode.name in _MANUAL_INPUT_MODES:
            base |= mav.MAV_MODE_FLAG_MANUAL_INPUT_ENABLED
        return base

    def _system_status(self) -> int:
        if self._truth.battery_frac < self._crit_threshold():
            return mav.MAV_STATE_CRITICAL
        return mav.MAV_STATE_ACTIVE if self._truth.armed else mav.MAV_STATE_STANDBY

    def _landed_state(self) -> int:
        if not self._truth.in_air:
            return mav.MAV_LANDED_STATE_ON_GROUND
        behaviour = self._active_behaviour()
        if behaviour == TAKEOFF:
            return mav.MAV_LANDED_STATE_TAKEOFF
        if behaviour == LAND or (behaviour == RTL and self._rtl_phase == "land"):
            return mav.MAV_LANDED_STATE_LANDING
        return mav.MAV_LANDED_STATE_IN_AIR

    def _snapshot(self) -> telemetry.Snapshot:
        t = self._truth
        vp = self.config.vehicle
        airborne = t.in_air
        current = (vp.battery_hover_power_w if airborne else vp.battery_idle_power_w) / max(
            1.0, battery_voltage_v(t, vp)
        )
        return telemetry.Snapshot(
            sim_time_s=self._sim_time_s,
            truth=replace(t, vd_m_s=reported_vd_m_s(t, vp)) if vp.reported_vd_bias_m_s else t,
            mav_autopilot=self._p.mav_autopilot,
            base_mode=self._base_mode(),
            custom_mode=self._mode.custom_mode,
            system_status=self._system_status(),
            gps_fix=self._gps_fix,
            position_valid=self._position_valid,
            # ArduPilot's pre-arm bit turns healthy before GUIDED may arm (MAVSDK is_armable too early, as real)
            prearm_ok=self._gps_fix if self._p.name == ARDUPILOT else self._position_valid,
            home_lat_deg=self.config.home_lat_deg,
            home_lon_deg=self.config.home_lon_deg,
            home_alt_m=self.config.home_alt_m,
            home_valid=self._home_valid,
            landed_state=self._landed_state(),
            battery_voltage_v=battery_voltage_v(t, vp),
            battery_current_a=current,
            battery_consumed_mah=self._consumed_mah,
            battery_energy_hj=self._energy_j / 100.0,
            throttle_pct=50 if airborne else 0,
            unix_time_offset_s=1.7e9,
        )

    def _producible(self, msg_id: int) -> bool:
        if msg_id == mav.MAVLINK_MSG_ID_EKF_STATUS_REPORT or msg_id == mav.MAVLINK_MSG_ID_POWER_STATUS:
            return self._p.name == ARDUPILOT
        return msg_id in telemetry.BUILDERS

    def _apply_default_rates(self, link: _Link) -> None:
        now = self._sim_time_s
        link.set_interval(mav.MAVLINK_MSG_ID_HEARTBEAT, 1.0, now)
        for msg_id, hz in self._p.default_rates_hz.items():
            link.set_interval(msg_id, 1.0 / hz, now)
        if self._p.name == ARDUPILOT:
            self._apply_sr_params(link, only_defaults=True)

    def _apply_sr_params(self, link: _Link, only_defaults: bool) -> None:
        # SRn_* rates (Hz) per stream group; SR0 serves every simulated link (one serial port per client).
        for group, msg_ids in AP_STREAM_GROUP_MESSAGES.items():
            hz = self.params.get(f"SR0_{group}")
            for msg_id in msg_ids:
                if only_defaults and msg_id in link.explicit:
                    continue
                if msg_id == mav.MAVLINK_MSG_ID_HEARTBEAT:
                    continue
                link.set_interval(msg_id, 1.0 / hz if hz > 0 else None, self._sim_time_s)

    def _send_due(self, now_s: float) -> None:
        snap: telemetry.Snapshot | None = None
        built: dict[int, object] = {}
        for link in list(self._links.values()):
            if not link.peer.alive:
                continue
            for msg_id, due in list(link.next_due_s.items()):
                if due > now_s + 1e-9:
                    continue
                interval = link.intervals_s[msg_id]
                link.next_due_s[msg_id] = due + interval if due + interval > now_s else now_s + interval
                if msg_id not in built:
                    if snap is None:
                        snap = self._snapshot()
                    builder = telemetry.BUILDERS.get(msg_id)
                    built[msg_id] = builder(snap) if builder else None
                msg = built[msg_id]
                if msg is not None:
                    link.encoder.send(msg)

    def _send_heartbeat_now(self) -> None:
        if not self._booted:
            return
        hb = telemetry.heartbeat(self._snapshot())
        for link in list(self._links.values()):
            link.encoder.send(hb)

    def _statustext(self, severity: int, text: str) -> None:
        log.info("STATUSTEXT %s", text)
        if not self._booted:
            return
        msg = mav.MAVLink_statustext_message(severity, text.encode()[:50])
        for link in list(self._links.values()):
            link.encoder.send(msg)

    # --- message handling -----------------------------------------------------------------------------------
    def _handle(self, link: _Link, msg) -> None:
        mtype = msg.get_type()
        if mtype in ("COMMAND_LONG", "COMMAND_INT"):
            self._handle_command(link, msg, mtype == "COMMAND_INT")
        elif mtype in ("SET_POSITION_TARGET_LOCAL_NED", "SET_POSITION_TARGET_GLOBAL_INT"):
            if self._for_me(msg):
                self._handle_setpoint(msg)
        elif mtype == "PARAM_REQUEST_LIST":
            if self._for_me(msg):
                for entry in self.params.entries():
                    self._send_param(link, entry)
        elif mtype == "PARAM_REQUEST_READ":
            if self._for_me(msg):
                pid = _param_name(msg.param_id)
                # param_index -1 means "by name"; otherwise the index wins (MAVLink parameter protocol)
                entry = self.params.entry_at(msg.param_index) if msg.param_index >= 0 else None
                entry = entry or self.params.entry(pid)
                if entry is not None:
                    self._send_param(link, entry)
        elif mtype == "PARAM_SET":
            if self._for_me(msg):
                self._handle_param_set(link, msg)
        elif mtype == "REQUEST_DATA_STREAM":
            if self._for_me(msg) and self._p.name == ARDUPILOT:
                self._handle_request_data_stream(link, msg)
        elif mtype == "TIMESYNC":
            if msg.tc1 == 0:
                link.encoder.send(mav.MAVLink_timesync_message(int(time.monotonic() * 1e9), msg.ts1))
        elif mtype in ("MISSION_REQUEST_LIST", "MISSION_COUNT", "MISSION_CLEAR_ALL"):
            if self._for_me(msg):
                self._handle_mission(link, msg)
        elif mtype == "PING":
            if msg.target_system == 0:
                link.encoder.send(
                    mav.MAVLink_ping_message(
                        msg.time_usec, msg.seq, msg.get_srcSystem(), msg.get_srcComponent()
                    )
                )
        elif mtype == "SET_MODE" and msg.target_system == self.config.system_id:
            result, text = self._request_mode_custom(msg.base_mode, msg.custom_mode, 0)
            # ArduPilot acks the SET_MODE message with its message id (11) as "command"; PX4 turns it into
            # DO_SET_MODE and acks that.
            acked = mav.MAVLINK_MSG_ID_SET_MODE if self._p.name == ARDUPILOT else mav.MAV_CMD_DO_SET_MODE
            self._ack(link, msg, acked, result, text)

    def _handle_mission(self, link: _Link, msg) -> None:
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

    def _for_me(self, msg) -> bool:
        ts = getattr(msg, "target_system", 0)
        tc = getattr(msg, "target_component", 0)
        return ts in (0, self.config.system_id) and tc in (0, mav.MAV_COMP_ID_AUTOPILOT1)

    def _send_param(self, link: _Link, entry) -> None:
        link.encoder.send(
            mav.MAVLink_param_value_message(
                entry.name.encode(),
                self.params.wire_value(entry),
                entry.param_type,
                len(self.params),
                entry.index,
            )
        )

    def _handle_param_set(self, link: _Link, msg) -> None:
        name = _param_name(msg.param_id)
        entry = self.params.set_from_wire(name, msg.param_value)
        if entry is None:
            log.info("PARAM_SET %r ignored (unknown parameter or bad value)", name)
            return
        log.info("param %s = %g", name, entry.value)
        for other in list(self._links.values()):  # the autopilot announces a change on every link
            self._send_param(other, entry)
        if name.startswith("SR0_"):
            for other in list(self._links.values()):
                self._apply_sr_params(other, only_defaults=True)  # SET_MESSAGE_INTERVAL choices stay

    def _handle_request_data_stream(self, link: _Link, msg) -> None:
        groups = AP_DATA_STREAM_GROUPS.get(msg.req_stream_id, ())
        hz = msg.req_message_rate if msg.start_stop else 0
        for group in groups:
            for msg_id in AP_STREAM_GROUP_MESSAGES[group]:
                link.explicit.add(msg_id)
                link.set_interval(msg_id, 1.0 / hz if hz > 0 else None, self._sim_time_s)

    def _ack(self, link: _Link, msg, command: int, result: int, text: str = "") -> None:
        self.commands_received.append((self._sim_time_s, command, result))
        if text:
            self._statustext(mav.MAV_SEVERITY_CRITICAL if result != ACCEPTED else mav.MAV_SEVERITY_INFO, text)
        link.encoder.send(
            mav.MAVLink_command_ack_message(
                command, result, 0, 0, msg.get_srcSystem(), msg.get_srcComponent()
            )
        )

    def _handle_command(self, link: _Link, msg, is_int: bool) -> None:
        if not self._for_me(msg):
            return
        cmd = msg.command
        p = [msg.param1, msg.param2, msg.param3, msg.param4]
        if is_int:
            p += [msg.x, msg.y, msg.z]
        else:
            p += [msg.param5, msg.param6, msg.param7]
        for i, wanted in enumerate(self._reject_next):
            if wanted is None or wanted == cmd:
                self._reject_next.pop(i)
                log.info("fault: command %d rejected", cmd)
                self._ack(link, msg, cmd, DENIED)
                return
        handler = {
            mav.MAV_CMD_COMPONENT_ARM_DISARM: self._cmd_arm,
            mav.MAV_CMD_NAV_TAKEOFF: self._cmd_takeoff,
            mav.MAV_CMD_NAV_LAND: self._cmd_land,
            mav.MAV_CMD_NAV_RETURN_TO_LAUNCH: self._cmd_rtl,
            mav.MAV_CMD_DO_SET_MODE: self._cmd_set_mode,
            mav.MAV_CMD_SET_MESSAGE_INTERVAL: lambda lk, p: self._cmd_set_interval(lk, p),
            mav.MAV_CMD_GET_MESSAGE_INTERVAL: lambda lk, p: self._cmd_get_interval(lk, p),
            mav.MAV_CMD_REQUEST_MESSAGE: lambda lk, p: self._cmd_request_message(lk, p, msg),
            mav.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES: lambda lk, p: self._cmd_request_message(
                lk, [mav.MAVLINK_MSG_ID_AUTOPILOT_VERSION], msg
            ),
            mav.MAV_CMD_GET_HOME_POSITION: lambda lk, p: self._cmd_request_message(
                lk, [mav.MAVLINK_MSG_ID_HOME_POSITION], msg
            ),
            mav.MAV_CMD_NAV_LOITER_UNLIM: lambda lk, p: self._request_mode(self._p.mode(self._p.hold_mode)),
            mav.MAV_CMD_DO_SET_HOME: lambda lk, p: (DENIED, ""),
            mav.MAV_CMD_DO_CHANGE_SPEED: self._cmd_change_speed,
            mav.MAV_CMD_DO_REPOSITION: lambda lk, p: self._cmd_reposition(
                p, is_int, getattr(msg, "frame", 0)
            ),
        }.get(cmd)
        if handler is None:
            log.info("command %d unsupported", cmd)
            self._ack(link, msg, cmd, UNSUPPORTED)
            return
        try:
            outcome = handler(link, p)
        except (ValueError, OverflowError) as exc:  # e.g. NaN where the command needs an integer
            log.info("command %d with unusable parameters %s: %s", cmd, p, exc)
            self._ack(link, msg, cmd, DENIED)
            return
        if isinstance(outcome, tuple):
            result, text = outcome
        else:
            result, text = outcome, ""
        if result is None:  # the handler already answered (message requests answer after their ack)
            return
        self._ack(link, msg, cmd, result, text)

    # --- commands -------------------------------------------------------------------------------------------
    def _cmd_arm(self, link: _Link, p: list) -> tuple[int, str]:
        arm = p[0] >= 0.5
        force = abs(p[1] - 21196.0) < 0.5
        px4 = self._p.name == PX4
        if arm:
            if self._truth.armed:
                return ACCEPTED, ""
            if not force:
                if not self._mode.armable:
                    return FAILED, f"Arm: {self._mode.name} mode not armable"
                if self._mode.needs_position and not self._position_valid:
                    if px4:
                        return TEMP_REJECTED, "Arming denied: Resolve system health failures first"
                    return FAILED, "PreArm: Need Position Estimate"
                if px4 and self._mode.behaviour == OFFBOARD and not self._offboard_signal_ok():
                    return TEMP_REJECTED, "Arming denied: offboard signal lost"
                if self._truth.battery_frac < self._crit_threshold():
                    return (
                        (TEMP_REJECTED, "Arming denied: low battery")
                        if px4
                        else (FAILED, "PreArm: Battery 1 low voltage failsafe")
                    )
            self._truth = replace(self._truth, armed=True)
            self._airborne_since_arm = False
            self._ground_time_s = 0.0
            self._hold_point = None
            if self._p.name == ARDUPILOT and self._mode.behaviour == GUIDED:
                self._target = None
            self._statustext(mav.MAV_SEVERITY_INFO, "Armed by external command" if px4 else "Arming motors")
            return ACCEPTED, ""
        if not self._truth.armed:
            return ACCEPTED, ""
        if self._truth.in_air and not force:
            return (DENIED, "Disarming denied: not landed") if px4 else (FAILED, "Disarm: vehicle is flying")
        self._disarm("Disarmed by external command")
        return ACCEPTED, ""

    def _cmd_takeoff(self, link: _Link, p: list) -> tuple[int, str]:
        px4 = self._p.name == PX4
        if not self._truth.armed:
            return (TEMP_REJECTED, "Takeoff denied: disarmed") if px4 else (FAILED, "Takeoff: not armed")
        if not self._position_valid:
            return (
                (TEMP_REJECTED, "Takeoff denied: no global position")
                if px4
                else (FAILED, "Takeoff: need position")
            )
        if px4:
            min_alt = self.params.get("MIS_TAKEOFF_ALT")
            alt_rel = min_alt
            text = f"Takeoff to {min_alt:.1f} meters above home"
            if math.isfinite(p[6]):
                alt_rel = p[6] - self.config.home_alt_m  # PX4 takes an AMSL altitude
                if alt_rel < min_alt:
                    text = f"Using minimum takeoff altitude: {min_alt:.2f} m"
                    alt_rel = min_alt
            self._set_mode(self._p.mode("AUTO.TAKEOFF"))
            self._takeoff_down_m = -alt_rel  # above home, also when already flying
            self._takeoff_started_s = self._sim_time_s
            return ACCEPTED, text
        if self._mode.behaviour != GUIDED:
            return FAILED, "Takeoff: mode must be GUIDED"
        if self._truth.in_air:
            return FAILED, "Takeoff: already flying"
        alt_rel = p[6] if math.isfinite(p[6]) and p[6] > 0 else 1.0
        self._takeoff_down_m = -alt_rel
        self._takeoff_started_s = self._sim_time_s
        self._target = None
        self._hold_point = (self._truth.north_m, self._truth.east_m, -alt_rel)
        return ACCEPTED, ""

    def _cmd_change_speed(self, link: _Link, p: list) -> tuple[int, str]:
        speed = p[1]
        if not math.isfinite(speed) or speed < 0:
            return ACCEPTED, ""  # -1: no change
        if self._p.name == PX4:
            self.params.set("MPC_XY_CRUISE", min(speed, self.params.get("MPC_XY_VEL_MAX")))
        else:
            self.params.set("WPNAV_SPEED", speed * 100.0)
        return ACCEPTED, ""

    def _cmd_reposition(self, p: list, is_int: bool, frame: int) -> tuple[int, str]:
        """Fly to a global point and hold there (PX4: in AUTO.LOITER; ArduPilot: a GUIDED position target)."""
        t = self._truth
        if not (t.armed and t.in_air and self._position_valid):
            return (TEMP_REJECTED if self._p.name == PX4 else FAILED), "Reposition: not flying"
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
        if self._p.name == PX4:
            self._set_mode(self._p.mode("AUTO.LOITER"))
            self._hold_point = point
            return ACCEPTED, ""
        if self._mode.behaviour != GUIDED:
            if not int(p[1]) & mav.MAV_DO_REPOSITION_FLAGS_CHANGE_MODE:
                return FAILED, "Reposition: mode must be GUIDED"
            self._set_mode(self._p.mode("GUIDED"))
        self._target = control.Target(point, (None, None, None), None, None, self._sim_time_s)
        self._takeoff_down_m = None
        self._guided_timed_out = False
        return ACCEPTED, ""

    def _cmd_land(self, link: _Link, p: list) -> int | tuple[int, str]:
        spec = self._p.mode("AUTO.LAND" if self._p.name == PX4 else "LAND")
        return self._request_mode(spec)

    def _cmd_rtl(self, link: _Link, p: list) -> int | tuple[int, str]:
        spec = self._p.mode("AUTO.RTL" if self._p.name == PX4 else "RTL")
        return self._request_mode(spec)

    def _cmd_set_mode(self, link: _Link, p: list) -> int | tuple[int, str]:
        if self._p.name == PX4:
            main, sub = int(p[1]), int(p[2])
            if main == 4 and sub == 0:
                sub = 3  # AUTO with no sub mode: PX4 goes to LOITER
            custom = px4_custom_mode(main, sub)
        else:
            custom = int(p[1])
        return self._request_mode_custom(int(p[0]), custom, 0)

    def _request_mode_custom(self, base_mode: int, custom_mode: int, _unused: int) -> tuple[int, str]:
        if not base_mode & mav.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
            return UNSUPPORTED, ""
        spec = self._p.mode_by_custom(custom_mode)
        if spec is None:
            return (DENIED if self._p.name == PX4 else FAILED), "Flight mode change failed"
        return self._request_mode(spec)

    def _request_mode(self, spec: ModeSpec) -> tuple[int, str]:
        if spec.name == self._mode.name:
            return ACCEPTED, ""
        refusal = self._mode_refusal(spec)
        if refusal:
            return (DENIED if self._p.name == PX4 else FAILED), refusal
        self._set_mode(spec)
        return ACCEPTED, ""

    def _mode_refusal(self, spec: ModeSpec) -> str:
        px4 = self._p.name == PX4
        # ArduCopter lets a disarmed vehicle enter any mode and leaves it to the arming checks; PX4 checks now.
        if spec.needs_position and not self._position_valid and (px4 or self._truth.armed):
            return (
                f"Switching to {spec.name} is currently not available" if px4 else "Flight mode change failed"
            )
        if spec.behaviour == MISSION:
            return "Mission rejected: no mission" if px4 else "Flight mode change failed: no mission"
        if spec.behaviour == OFFBOARD and not self._offboard_signal_ok():
            return "Switching to Offboard is currently not available"
        if spec.behaviour == TAKEOFF and not self._truth.armed:
            return "Takeoff denied: disarmed"
        return ""

    def _cmd_set_interval(self, link: _Link, p: list) -> int:
        msg_id, interval_us = int(p[0]), p[1]
        if not self._producible(msg_id) and msg_id != mav.MAVLINK_MSG_ID_HEARTBEAT:
            return DENIED if self._p.name == PX4 else FAILED
        link.explicit.add(msg_id)
        if interval_us < 0:
            link.set_interval(msg_id, None, self._sim_time_s)
        elif interval_us == 0:
            hz = self._p.default_rates_hz.get(msg_id, 1.0 if msg_id == mav.MAVLINK_MSG_ID_HEARTBEAT else 0.0)
            link.set_interval(msg_id, 1.0 / hz if hz > 0 else None, self._sim_time_s)
        else:
            link.set_interval(msg_id, max(interval_us * 1e-6, 0.002), self._sim_time_s)
        return ACCEPTED

    def _cmd_get_interval(self, link: _Link, p: list) -> int:
        msg_id = int(p[0])
        interval = link.intervals_s.get(msg_id)
        link.encoder.send(
            mav.MAVLink_message_interval_message(msg_id, int(interval * 1e6) if interval else -1)
        )
        return ACCEPTED

    def _cmd_request_message(self, link: _Link, p: list, msg) -> None:
        msg_id = int(p[0])
        cmd = msg.command
        if msg_id == mav.MAVLINK_MSG_ID_AUTOPILOT_VERSION:
            self._ack(link, msg, cmd, ACCEPTED)
            link.encoder.send(self._autopilot_version())
            return
        if msg_id == mav.MAVLINK_MSG_ID_PARAM_VALUE:
            entry = self.params.entry_at(int(p[1]))
            self._ack(link, msg, cmd, ACCEPTED if entry else FAILED)
            if entry:
                self._send_param(link, entry)
            return
        builder = telemetry.BUILDERS.get(msg_id)
        if builder is None or not self._producible(msg_id):
            self._ack(link, msg, cmd, UNSUPPORTED if self._p.name == PX4 else FAILED)
            return
        out = builder(self._snapshot())
        if out is None:  # e.g. HOME_POSITION before home is set
            self._ack(link, msg, cmd, FAILED)
            return
        self._ack(link, msg, cmd, ACCEPTED)
        link.encoder.send(out)
        return

    def _autopilot_version(self):
        uid = 0x53494D0000000000 | (self.config.system_id << 8) | (1 if self._p.name == PX4 else 3)
        return mav.MAVLink_autopilot_version_message(
            self._p.capabilities,
            self._p.flight_sw_version,
            0,
            0,
            0x00010000,
            [0] * 8,
            [0] * 8,
            [0] * 8,
            0x1209 if self._p.name == ARDUPILOT else 0x26AC,
            0x5741 if self._p.name == ARDUPILOT else 0x0011,
            uid,
        )

    # --- setpoints ------------------------------------------------------------------------------------------
    def _handle_setpoint(self, msg) -> None:
        frame = msg.coordinate_frame
        mask = msg.type_mask
        fields: dict[str, float] = {"type_mask": mask}
        is_global = msg.get_type() == "SET_POSITION_TARGET_GLOBAL_INT"
        names = ("lat_int", "lon_int", "alt") if is_global else ("x", "y", "z")
        for i, name in enumerate(names):
            if not mask & (1 << i):
                fields[name] = getattr(msg, name)
        for i, name in enumerate(("vx", "vy", "vz")):
            if not mask & (1 << (3 + i)):
                fields[name] = msg.vx if i == 0 else (msg.vy if i == 1 else msg.vz)
        if not mask & control.IGNORE_YAW:
            fields["yaw"] = msg.yaw
        if not mask & control.IGNORE_YAW_RATE:
            fields["yaw_rate"] = msg.yaw_rate
        self._setpoints.append(SetpointRecord(self._sim_time_s, time.monotonic(), frame, fields))

        target = self._decode_setpoint(msg, is_global)
        if target is None:
            if frame not in self._warned_frames:
                self._warned_frames.add(frame)
                log.warning("%s ignores SET_POSITION_TARGET in frame %d", self._p.name, frame)
            return
        self._last_setpoint_s = self._sim_time_s
        behaviour = self._mode.behaviour
        if behaviour == OFFBOARD or behaviour == GUIDED or self._p.name == PX4:
            # PX4 keeps the latest offboard setpoint even outside OFFBOARD (needed to switch in);
            # ArduPilot acts on targets only in GUIDED, where one cancels a take-off still under way.
            if self._p.name == ARDUPILOT:
                if behaviour != GUIDED:
                    return
                self._takeoff_down_m = None
                self._guided_timed_out = False
            if behaviour in (OFFBOARD, GUIDED):
                self._hold_point = None  # a later hold brakes and holds where the vehicle is then
            self._target = target

    def _decode_setpoint(self, msg, is_global: bool) -> control.Target | None:
        if is_global:
            home = (self.config.home_lat_deg, self.config.home_lon_deg, self.config.home_alt_m)
            return control.decode_global(
                msg.coordinate_frame,
                msg.type_mask,
                msg.lat_int,
                msg.lon_int,
                msg.alt,
                (msg.vx, msg.vy, msg.vz),
                msg.yaw,
                msg.yaw_rate,
                home,
                self._sim_time_s,
            )
        if msg.coordinate_frame not in self._p.local_setpoint_frames:
            return None
        return control.decode_local(
            msg.coordinate_frame,
            msg.type_mask,
            (msg.x, msg.y, msg.z),
            (msg.vx, msg.vy, msg.vz),
            msg.yaw,
            msg.yaw_rate,
            self._truth,
            self._sim_time_s,
            yaw_relative_in_body=self._p.name == ARDUPILOT,
        )

    # --- modes and control ----------------------------------------------------------------------------------
    def _set_mode(self, spec: ModeSpec) -> None:
        if spec.name == self._mode.name:
            return
        log.info("%s mode %s -> %s at t=%.2f s", self._p.name, self._mode.name, spec.name, self._sim_time_s)
        self._mode = spec
        if self._p.heartbeat_on_mode_change:
            self._send_heartbeat_now()  # ArduPilot (since 2019, PR 11659); PX4 only beats at its stream rate
        self._hold_point = None
        self._rtl_phase = "climb"
        self._rtl_climb_point = None
        if spec.behaviour != TAKEOFF:
            self._takeoff_down_m = None
        if self._p.name == ARDUPILOT and spec.behaviour == GUIDED:
            self._target = None  # GUIDED starts by holding where it is
            self._guided_timed_out = False

    def _offboard_signal_ok(self) -> bool:
        return (self._sim_time_s - self._last_setpoint_s) <= self.params.get(
            "COM_OF_LOSS_T"
        ) and self._target is not None

    def _failsafes(self, t: float) -> None:
        behaviour = self._mode.behaviour
        if self._p.name == PX4 and behaviour == OFFBOARD and not self._offboard_signal_ok():
            self._offboard_lost()
        target = self._target
        if (
            self._p.name == ARDUPILOT
            and behaviour == GUIDED
            and target is not None
            and target.has_velocity
            and not self._guided_timed_out
            and t - target.time_s > self.params.get("GUID_TIMEOUT")
        ):
            self._guided_timed_out = True  # GUIDED_POSVEL_TIMEOUT: velocity goes to zero
            self._hold_point = None
            log.info("GUIDED velocity target timed out at t=%.2f s", t)
        self._check_battery()

    def _offboard_lost(self) -> None:
        """PX4's offboard-loss failsafe (COM_OF_LOSS_T passed). The simulator has no RC, so PX4 skips
        COM_OBL_RC_ACT and takes the RC-loss action NAV_RCL_ACT (real SITL: straight to Return, climbing)."""
        action = int(self.params.get("NAV_RCL_ACT"))
        if action == 2 and self._home_valid:
            spec, what = self._p.mode("AUTO.RTL"), "Return"
        elif action == 3:
            spec, what = self._p.mode("AUTO.LAND"), "Land"
        else:
            spec, what = self._p.mode(self._p.hold_mode), "Hold"
        self._statustext(mav.MAV_SEVERITY_CRITICAL, f"Failsafe activated: offboard signal lost, {what}")
        self._set_mode(spec)
        if spec.behaviour == RTL:
            rtl_alt = self.params.get("RTL_RETURN_ALT")
            self._statustext(mav.MAV_SEVERITY_INFO, f"RTL: start return at {rtl_alt:.0f} m above home")

    # --- offline lock-step use (trace replays, flight.sim.traces): never while start()ed -------------------
    def offline_airborne(self, alt_m: float) -> None:
        """Booted, estimator ready, armed and hovering at alt_m in OFFBOARD (PX4) / GUIDED (ArduPilot)."""
        if self._thread is not None:
            raise RuntimeError("offline use only: the simulator is running")
        self._booted = self._gps_fix = self._position_valid = self._home_valid = True
        self._truth = replace(self._truth, armed=True, down_m=-float(alt_m), time_s=self._sim_time_s)
        self._airborne_since_arm = self._flying = True
        self._set_mode(self._p.mode("OFFBOARD" if self._p.name == PX4 else "GUIDED"))
        self.offline_body_setpoint(0.0, 0.0, 0.0, 0.0)

    def offline_body_setpoint(self, forward_m_s: float, right_m_s: float, down_m_s: float,
                              yawspeed_deg_s: float) -> None:
        """One body-frame velocity + yaw-rate setpoint, as the link sends it (frame and type mask per autopilot)."""
        frame = mav.MAV_FRAME_BODY_NED if self._p.name == PX4 else mav.MAV_FRAME_BODY_OFFSET_NED
        mask = control.IGNORE_POS | control.IGNORE_ACC | control.IGNORE_YAW
        msg = mav.MAVLink_set_position_target_local_ned_message(
            int(self._sim_time_s * 1000), 1, 1, frame, mask, 0.0, 0.0, 0.0, forward_m_s, right_m_s, down_m_s,
            0.0, 0.0, 0.0, 0.0, math.radians(yawspeed_deg_s))
        self._handle_setpoint(msg)

    def offline_advance(self, dt_s: float) -> None:
        """Step the simulated time by dt_s (one physics step)."""
        self._step(dt_s)

    def offline_reported(self) -> tuple[float, ...]:
        """(north, east, down, vn, ve, vd, yaw_deg signed, yawspeed) as LOCAL_POSITION_NED / ATTITUDE report it."""
        t = self._snapshot().truth
        yaw = (t.yaw_deg + 180.0) % 360.0 - 180.0
        return (t.north_m, t.east_m, t.down_m, t.vn_m_s, t.ve_m_s, t.vd_m_s, yaw, t.yaw_rate_deg_s)

    def _active_behaviour(self) -> str:
        behaviour = self._mode.behaviour
        if self._p.name == ARDUPILOT and behaviour == GUIDED and self._takeoff_down_m is not None:
            return TAKEOFF
        return behaviour

    def _hold_target(self, horizontal_only: bool = False) -> VelocityTarget:
        t = self._truth
        if self._hold_point is None:
            if not t.in_air:
                self._hold_point = (t.north_m, t.east_m, 0.0)
            elif math.hypot(t.vn_m_s, t.ve_m_s) < _HOLD_CAPTURE_SPEED_M_S and (
                horizontal_only or abs(t.vd_m_s) < _HOLD_CAPTURE_SPEED_M_S
            ):
                self._hold_point = (t.north_m, t.east_m, t.down_m)
            else:
                return VelocityTarget()  # brake first
        return self._goto(self._hold_point, self._cruise_m_s())

    def _goto(
        self,
        point: tuple[float, float, float],
        speed_m_s: float,
        vd_limit: tuple[float, float] | None = None,
        yaw_rate_deg_s: float = 0.0,
    ) -> VelocityTarget:
        vmax = self.config.vehicle.max_vertical_speed_m_s
        up, down = vd_limit or (vmax, vmax)
        return control.goto(self._truth, point, speed_m_s, up, down, yaw_rate_deg_s)

    def _cruise_m_s(self) -> float:
        if self._p.name == PX4:
            return self.params.get("MPC_XY_CRUISE")
        return self.params.get("WPNAV_SPEED") / 100.0

    def _land_speed_m_s(self) -> float:
        # Both descend faster high up and at the final landing speed below 10 m (PX4 MPC_LAND_ALT1,
        # ArduCopter LAND_ALT_LOW).
        high = self._truth.altitude_m > 10.0
        if self._p.name == PX4:
            return self.params.get("MPC_Z_VEL_MAX_DN" if high else "MPC_LAND_SPEED")
        if high:
            fast_cm_s = self.params.get("LAND_SPEED_HIGH") or self.params.get("WPNAV_SPEED_DN")
            return fast_cm_s / 100.0
        return self.params.get("LAND_SPEED") / 100.0

    def _climb_speed_m_s(self) -> float:
        """Take-off climb rate, ramped up from zero as both autopilots do (PX4 MPC_TKO_RAMP_T, ArduCopter
        WPNAV_ACCEL_Z)."""
        elapsed_s = self._sim_time_s - self._takeoff_started_s
        if self._p.name == PX4:
            full = self.params.get("MPC_TKO_SPEED")
            ramp_s = self.params.get("MPC_TKO_RAMP_T")
        else:
            full = self.params.get("WPNAV_SPEED_UP") / 100.0
            ramp_s = full / max(0.1, self.params.get("WPNAV_ACCEL_Z") / 100.0)
        return full if ramp_s <= 0 else max(0.1, full * min(1.0, elapsed_s / ramp_s))

    def _velocity_target(self) -> VelocityTarget:
        t = self._truth
        if not t.armed:
            return VelocityTarget()
        behaviour = self._active_behaviour()
        if behaviour == TAKEOFF and self._takeoff_down_m is not None:
            hp = self._hold_point or (t.north_m, t.east_m, self._takeoff_down_m)
            self._hold_point = (hp[0], hp[1], self._takeoff_down_m)
            return self._goto(self._hold_point, self._cruise_m_s(), (self._climb_speed_m_s(), 1.0))
        if behaviour == LAND or (behaviour == RTL and self._rtl_phase == "land"):
            horizontal = self._hold_target(horizontal_only=True)  # brake, then hold where it stopped
            return replace(horizontal, vd_m_s=self._land_speed_m_s())
        if behaviour == RTL:
            return self._rtl_target()
        if behaviour == OFFBOARD or (behaviour == GUIDED and self._p.name == ARDUPILOT):
            if self._target is None:
                return self._hold_target()
            if behaviour == GUIDED and not self._flying:
                # ArduCopter does not take off on a target (land_complete keeps the motors down): it needs
                # NAV_TAKEOFF, and a target arriving early in a take-off cancels it, so the vehicle settles back.
                return VelocityTarget(vd_m_s=self._land_speed_m_s() if t.in_air else 0.0)
            if self._guided_timed_out:
                return self._hold_target()
            return self._track_target(self._target)
        return self._hold_target()

    def _track_target(self, tg: control.Target) -> VelocityTarget:
        return control.track(self._truth, tg)

    def _rtl_target(self) -> VelocityTarget:
        t = self._truth
        rtl_alt = (
            self.params.get("RTL_RETURN_ALT") if self._p.name == PX4 else self.params.get("RTL_ALT") / 100.0
        )
        if self._rtl_phase == "climb":
            if not t.in_air:
                self._rtl_phase = "land"
                return VelocityTarget()
            if t.altitude_m >= rtl_alt - 0.3 or math.hypot(t.north_m, t.east_m) < 1.0:
                self._rtl_phase = "return"
                self._rtl_climb_point = None
            else:
                # climb over the point where the return began (the vehicle brakes, then comes back to it)
                if self._rtl_climb_point is None:
                    self._rtl_climb_point = (t.north_m, t.east_m)
                point = (self._rtl_climb_point[0], self._rtl_climb_point[1], -rtl_alt)
                return self._goto(point, self._cruise_m_s())
        if self._rtl_phase == "return":
            cruise_alt = max(t.altitude_m, min(rtl_alt, t.altitude_m))
            if math.hypot(t.north_m, t.east_m) < 0.5 and math.hypot(t.vn_m_s, t.ve_m_s) < 0.3:
                self._rtl_phase = "land"
                self._hold_point = (0.0, 0.0, 0.0)
                return VelocityTarget()
            return self._goto((0.0, 0.0, -cruise_alt), self._cruise_m_s())
        return VelocityTarget()

    def _after_step(self, dt: float) -> None:
        t = self._truth
        if not t.armed:
            return
        if t.in_air:
            self._airborne_since_arm = True
            self._ground_time_s = 0.0
            if t.altitude_m > _FLYING_ALT_M:
                self._flying = True
        else:
            self._ground_time_s += dt
            self._flying = False
        behaviour = self._active_behaviour()
        # take-off finished
        if (
            behaviour == TAKEOFF
            and self._takeoff_down_m is not None
            and t.down_m <= self._takeoff_down_m + 0.2
        ):
            if self._p.name == PX4:
                self._statustext(mav.MAV_SEVERITY_INFO, "Takeoff complete")
                point = (t.north_m, t.east_m, self._takeoff_down_m)
                self._set_mode(self._p.mode(self._p.hold_mode))
                self._hold_point = point
            else:
                self._hold_point = (t.north_m, t.east_m, self._takeoff_down_m)
                self._takeoff_down_m = None
            return
        # landing and automatic disarm
        landing = behaviour == LAND or (behaviour == RTL and self._rtl_phase == "land")
        if t.in_air:
            return
        if self._p.name == PX4:
            limit = (
                self.params.get("COM_DISARM_LAND") + _LAND_DETECT_S
                if self._airborne_since_arm
                else self.params.get("COM_DISARM_PRFLT")
            )
            if limit > 0 and self._ground_time_s >= limit and behaviour != TAKEOFF:
                self._disarm(
                    "Disarmed by landing"
                    if self._airborne_since_arm
                    else "Disarmed by auto preflight disarming"
                )
        else:
            limit = _LAND_DETECT_S if landing else self.params.get("DISARM_DELAY")
            if limit > 0 and self._ground_time_s >= limit and behaviour != TAKEOFF:
                self._disarm("Disarming motors")

    def _disarm(self, reason: str) -> None:
        self._truth = replace(
            self._truth, armed=False, vn_m_s=0.0, ve_m_s=0.0, vd_m_s=0.0, yaw_rate_deg_s=0.0
        )
        self._takeoff_down_m = None
        self._hold_point = None
        self._ground_time_s = 0.0
        if self._p.name == ARDUPILOT and self._mode.behaviour == GUIDED:
            self._target = None
        self._statustext(mav.MAV_SEVERITY_INFO, reason)

    # --- battery --------------------------------------------------------------------------------------------
    def _crit_threshold(self) -> float:
        return self.params.get("BAT_CRIT_THR") if self._p.name == PX4 else 0.10

    def _account_battery(self, before: VehicleTruth, dt: float) -> None:
        vp = self.config.vehicle
        power = vp.battery_hover_power_w if before.in_air else vp.battery_idle_power_w
        self._energy_j += power * dt
        self._consumed_mah += power / max(1.0, battery_voltage_v(before, vp)) * dt / 3.6

    def _check_battery(self) -> None:
        frac = self._truth.battery_frac
        if self._p.name == PX4:
            levels = (
                (self.params.get("BAT_EMERGEN_THR"), 3, "Emergency battery level! Land immediately"),
                (self.params.get("BAT_CRIT_THR"), 2, "Critical battery level! Land now"),
                (self.params.get("BAT_LOW_THR"), 1, "Low battery level! Return advised"),
            )
        else:
            volt = battery_voltage_v(self._truth, self.config.vehicle)
            levels = (
                (0.10, 2, f"Battery 1 is critical {volt:.2f}V"),
                (0.20, 1, f"Battery 1 is low {volt:.2f}V"),
            )
        for threshold, level, text in levels:
            if frac < threshold:
                if self._battery_warned < level:
                    self._battery_warned = level
                    self._statustext(
                        mav.MAV_SEVERITY_CRITICAL if level > 1 else mav.MAV_SEVERITY_WARNING, text
                    )
                return

    # --- scheduled faults -----------------------------------------------------------------------------------
    def _apply_scheduled(self, fault: ScheduledFault) -> None:
        log.info("scheduled fault: %s", fault.describe())
        if fault.kind == "drop":
            self.drop_link(float(fault.arg) if fault.arg else None)
        elif fault.kind == "latency":
            self.set_latency(float(fault.arg))
        elif fault.kind == "loss":
            self.set_packet_loss(float(fault.arg))
        elif fault.kind == "mode":
            self.pilot_mode_change(fault.arg)
        elif fault.kind == "battery":
            self.set_battery(float(fault.arg))
        elif fault.kind == "reject":
            self.reject_next_command(int(fault.arg) if fault.arg else None)


def _param_name(raw) -> str:
    if isinstance(raw, bytes):
        raw = raw.decode("ascii", errors="replace")
    return raw.split("\x00", 1)[0].strip()


__all__ = ["SetpointRecord", "SimAutopilot", "SimConfig"]
