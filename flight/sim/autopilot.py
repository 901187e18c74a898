"""The simulated autopilot: a kinematic multicopter behind a MAVLink endpoint with a PX4 or ArduPilot personality.

One loop thread owns the vehicle, the modes and the telemetry schedule; socket threads only parse and enqueue.
Simulated time runs `speedup` x wall time; every autopilot timer and telemetry rate is in simulated time.
This class wires the handlers (flight.sim.streams, .parameters, .setpoints, .commands, .modes, .battery) to one
shared state (flight.sim.state) and runs the loop, the sockets and the fault hooks.
"""

from __future__ import annotations

import heapq
import itertools
import logging
import math
import queue
import threading
import time
from collections.abc import Callable
from dataclasses import replace

from pymavlink.dialects.v20 import ardupilotmega as mav

from flight.control.checks import check_range
from flight.control.types import ConfigError
from flight.sim import control, telemetry
from flight.sim.battery import Battery
from flight.sim.commands import Commands
from flight.sim.config import SimConfig
from flight.sim.faults import NetworkFaults, ScheduledFault
from flight.sim.gimbal import SimGimbal
from flight.sim.modes import Modes
from flight.sim.parameters import ParamProtocol
from flight.sim.params import ParamStore
from flight.sim.personality import ARDUPILOT, PX4, Personality, personality
from flight.sim.setpoints import SetpointRecord, Setpoints
from flight.sim.state import SimState
from flight.sim.streams import Link, Streams, for_me
from flight.sim.transport import (
    Peer,
    PtyEndpoint,
    TcpClientEndpoint,
    TcpEndpoint,
    UdpEndpoint,
    parse_address,
)
from flight.sim.vehicle import VehicleTruth, battery_voltage_v, reported_vd_m_s, step

Endpoint = UdpEndpoint | TcpEndpoint | TcpClientEndpoint | PtyEndpoint

log = logging.getLogger(__name__)


class SimAutopilot:
    """A simulated PX4 or ArduCopter on loopback. Thread-safe; use as a context manager or start()/stop()."""

    def __init__(self, config: SimConfig | None = None) -> None:
        self.config = config or SimConfig()
        self.personality: Personality = personality(self.config.autopilot)
        self.p = self.personality
        self.params = ParamStore(self.p.params, bytewise=self.p.param_bytewise)
        for name, value in self.config.params.items():
            self.params.set(name, value)
        self.faults = NetworkFaults(seed=self.config.seed)
        self._lock = threading.RLock()
        self._changed = threading.Condition(self._lock)
        self._inbox: queue.Queue = queue.Queue()
        self._pending_in: list = []  # heap of (deliver_wall_s, n, link, msg)
        self._pending_out: list = []  # heap of (deliver_wall_s, n, peer, data)
        self._counter = itertools.count()
        self._endpoints: list[Endpoint] = []
        self._links: dict[str, Link] = {}
        self._thread: threading.Thread | None = None
        self._stop = threading.Event()
        self._listeners: list[Callable[[VehicleTruth], None]] = []
        self._scheduled = sorted(self.config.faults, key=lambda f: f.at_s)
        self.endpoints: dict[str, tuple[str, int]] = {}
        self.gcs_endpoints: list[tuple[str, int]] = []
        self._wall0 = 0.0
        self._sim0 = 0.0

        self.state = SimState(truth=VehicleTruth(yaw_deg=0.0), mode=self.p.mode(self.p.initial_mode))
        vehicle = self.config.vehicle
        self.streams = Streams(self.state, self.p, self.params, self._links, self.snapshot)
        self.battery = Battery(self.state, self.p, self.params, vehicle, self.streams)
        self.modes = Modes(self.state, self.p, self.params, vehicle, self.streams, self.battery)
        self._setpoints = Setpoints(self.state, self.p, self.config)
        self.param_protocol = ParamProtocol(self.params, self.streams)
        self.commands = Commands(self.state, self.p, self.params, self.config, self.streams, self.modes,
                                 self.battery, self.param_protocol, self.snapshot)
        self.commands_received = self.commands.received  # (sim_time_s, MAV_CMD, MAV_RESULT)
        self.gimbal = SimGimbal(self.state, self.p, self.params, self.streams, self.commands.ack,
                                self.config.system_id)

    # --- lifecycle -------------------------------------------------------------------------------------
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
        self._thread = threading.Thread(target=self._run, name=f"sim-{self.p.name}", daemon=True)
        self._thread.start()
        log.info(
            "simulated %s listening on %s (speed-up %.3g)", self.p.name, self.endpoints, self.config.speedup
        )
        log.debug(  # every field (about 1,200 characters): for a debug log, not the terminal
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

    def __enter__(self) -> SimAutopilot:  # noqa: PYI034 (typing.Self is 3.11+, and no typing_extensions)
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

    # --- observation -----------------------------------------------------------------------------------
    def truth(self) -> VehicleTruth:
        with self._lock:
            return self.state.truth

    @property
    def mode(self) -> str:
        """The flight mode as a neutral name (flight.control.types.FlightMode)."""
        with self._lock:
            return self.state.mode.neutral

    @property
    def autopilot_mode(self) -> str:
        """The flight mode as the autopilot names it (e.g. 'AUTO.LOITER', 'GUIDED')."""
        with self._lock:
            return self.state.mode.name

    @property
    def armed(self) -> bool:
        with self._lock:
            return self.state.truth.armed

    @property
    def sim_time_s(self) -> float:
        with self._lock:
            return self.state.sim_time_s

    @property
    def setpoints(self) -> list[SetpointRecord]:
        with self._lock:
            return list(self._setpoints.records)

    @property
    def position_valid(self) -> bool:
        with self._lock:
            return self.state.position_valid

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

    # --- faults ----------------------------------------------------------------------------------------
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
        check_range("battery frac", frac, 0.0, 1.0)
        with self._lock:
            self.state.truth = replace(self.state.truth, battery_frac=float(frac))
            self.state.battery_warned = 0
            self.battery.check()

    def reject_next_command(self, command_id: int | None = None) -> None:
        """The next COMMAND_LONG/COMMAND_INT (of this MAV_CMD, or any) is answered MAV_RESULT_DENIED."""
        with self._lock:
            self.commands.reject_next.append(command_id)

    def refuse_mode(self, mode_name: str, refuse: bool = True) -> None:
        """From now on the autopilot refuses to enter this mode (its own or a neutral name), from a command,
        SET_MODE or the pilot's switch alike, with its usual refusal (DENIED / FAILED and a STATUSTEXT)."""
        spec = self.p.resolve_mode_name(mode_name)
        with self._lock:
            (self.modes.refused.add if refuse else self.modes.refused.discard)(spec.name)
        log.info("fault: mode %s %s", spec.name, "refused" if refuse else "allowed again")

    def pilot_mode_change(self, mode_name: str) -> bool:
        """As if the pilot flipped the RC mode switch: no command, no ACK, only the new mode in HEARTBEAT.

        Accepts the autopilot's own name or a neutral one. Returns False when the autopilot refuses the mode
        (it then says why in a STATUSTEXT, as the real one does).
        """
        spec = self.p.resolve_mode_name(mode_name)
        with self._lock:
            refusal = self.modes.refusal(spec)
            if refusal:
                self.streams.statustext(mav.MAV_SEVERITY_CRITICAL, refusal)
                return False
            log.info("fault: pilot switched mode to %s", spec.name)
            self.modes.set_mode(spec)
            return True

    # --- socket side (other threads) -------------------------------------------------------------------
    def _on_peer(self, peer: Peer) -> None:
        with self._lock:
            link = Link(peer, self._emit, self.config.system_id)
            self._links[peer.key] = link
            self.streams.apply_default_rates(link)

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

    # --- the loop --------------------------------------------------------------------------------------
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
        if target_sim - self.state.sim_time_s > max_sim_per_pass_s:
            # The machine is too slow for this speed-up: let simulated time slip rather than jump.
            target_sim = self.state.sim_time_s + max_sim_per_pass_s
            self._sim0, self._wall0 = target_sim, now
        if self.state.booted:
            while self._pending_in and self._pending_in[0][0] <= now:
                _, _, link, msg = heapq.heappop(self._pending_in)
                if link.peer.alive:
                    self._handle(link, msg)
        else:
            self._pending_in = [item for item in self._pending_in if item[0] > now]
            heapq.heapify(self._pending_in)
        dt = self.config.physics_dt_s
        while self.state.sim_time_s + dt <= target_sim + 1e-9:
            self._step(dt)
        while self._pending_out and self._pending_out[0][0] <= now:
            _, _, peer, data = heapq.heappop(self._pending_out)
            peer.send(data)

    def _step(self, dt: float) -> None:
        t = self.state.sim_time_s + dt
        self.state.sim_time_s = t
        cfg = self.config
        if not self.state.booted and t >= cfg.boot_delay_s:
            self._boot()
        ekf_s = cfg.resolved_ekf_gps_delay_s
        if not self.state.gps_fix and t >= min(cfg.gps_fix_delay_s, ekf_s):
            self.state.gps_fix = True
            if self.p.name == ARDUPILOT:
                self.streams.statustext(mav.MAV_SEVERITY_INFO, "GPS 1: detected u-blox at 230400 baud")
        if not self.state.position_valid and t >= ekf_s:
            self._on_ekf_uses_gps()
        while self._scheduled and self._scheduled[0].at_s <= t:
            self._apply_scheduled(self._scheduled.pop(0))

        self.modes.failsafes(t)
        target = self.modes.velocity_target()
        before = self.state.truth
        self.state.truth = step(before, target, cfg.vehicle, dt)
        self.battery.account(before, dt)
        self.modes.after_step(dt)
        self.gimbal.step(dt)
        for cb in list(self._listeners):
            try:
                cb(self.state.truth)
            except Exception:
                log.exception("step listener failed; removed")
                self._listeners.remove(cb)
        if self.state.booted:
            self.streams.send_due(t)
            self.gimbal.send_due(t)

    # --- boot, estimator and report --------------------------------------------------------------------
    def _boot(self) -> None:
        self.state.booted = True
        if self.p.name == ARDUPILOT:
            self.streams.statustext(mav.MAV_SEVERITY_INFO, "ArduCopter V4.6.0 (followme sim)")
            self.streams.statustext(mav.MAV_SEVERITY_INFO, "Frame: QUAD/X")
            self.streams.statustext(mav.MAV_SEVERITY_INFO, "EKF3 IMU0 initialised")
        else:
            self.streams.statustext(mav.MAV_SEVERITY_INFO, "[followme sim] PX4 v1.15.0, SIH quadrotor")
        log.info("%s booted at t=%.2f s", self.p.name, self.state.sim_time_s)

    def _on_ekf_uses_gps(self) -> None:
        self.state.position_valid = True
        self.state.home_valid = True
        if self.p.name == ARDUPILOT:
            self.streams.statustext(mav.MAV_SEVERITY_INFO, "EKF3 IMU0 origin set")
            self.streams.statustext(mav.MAV_SEVERITY_INFO, "EKF3 IMU0 is using GPS")
        else:
            self.streams.statustext(mav.MAV_SEVERITY_INFO, "home set")
        home = telemetry.home_position(self.snapshot())
        if home is not None and self.state.booted:
            self.streams.broadcast(home)

    def _system_status(self) -> int:
        if self.state.truth.battery_frac < self.battery.crit_threshold():
            return mav.MAV_STATE_CRITICAL
        return mav.MAV_STATE_ACTIVE if self.state.truth.armed else mav.MAV_STATE_STANDBY

    def snapshot(self) -> telemetry.Snapshot:
        t = self.state.truth
        vp = self.config.vehicle
        airborne = t.in_air
        current = (vp.battery_hover_power_w if airborne else vp.battery_idle_power_w) / max(
            1.0, battery_voltage_v(t, vp)
        )
        return telemetry.Snapshot(
            sim_time_s=self.state.sim_time_s,
            truth=replace(t, vd_m_s=reported_vd_m_s(t, vp)) if vp.reported_vd_bias_m_s else t,
            mav_autopilot=self.p.mav_autopilot,
            base_mode=self.modes.base_mode(),
            custom_mode=self.state.mode.custom_mode,
            system_status=self._system_status(),
            gps_fix=self.state.gps_fix,
            position_valid=self.state.position_valid,
            # ArduPilot's pre-arm bit turns healthy before GUIDED may arm (MAVSDK is_armable too early, as real)
            prearm_ok=self.state.gps_fix if self.p.name == ARDUPILOT else self.state.position_valid,
            home_lat_deg=self.config.home_lat_deg,
            home_lon_deg=self.config.home_lon_deg,
            home_alt_m=self.config.home_alt_m,
            home_valid=self.state.home_valid,
            landed_state=self.modes.landed_state(),
            battery_voltage_v=battery_voltage_v(t, vp),
            battery_current_a=current,
            battery_consumed_mah=self.state.consumed_mah,
            battery_energy_hj=self.state.energy_j / 100.0,
            throttle_pct=50 if airborne else 0,
            unix_time_offset_s=1.7e9,
        )

    # --- message dispatch ------------------------------------------------------------------------------
    def _handle(self, link: Link, msg) -> None:
        mtype = msg.get_type()
        mine = for_me(msg, self.config.system_id)
        if mtype in ("COMMAND_LONG", "COMMAND_INT"):
            if not self.gimbal.handle_command(link, msg):
                self.commands.handle(link, msg, mtype == "COMMAND_INT")
        elif mtype == "GIMBAL_MANAGER_SET_PITCHYAW":
            self.gimbal.handle_set_pitchyaw(msg)
        elif mtype == "GIMBAL_MANAGER_SET_ATTITUDE":
            self.gimbal.handle_set_attitude(msg)
        elif mtype in ("SET_POSITION_TARGET_LOCAL_NED", "SET_POSITION_TARGET_GLOBAL_INT"):
            if mine:
                self._setpoints.handle(msg)
        elif mtype == "PARAM_REQUEST_LIST":
            if mine:
                self.param_protocol.request_list(link)
        elif mtype == "PARAM_REQUEST_READ":
            if mine:
                self.param_protocol.request_read(link, msg)
        elif mtype == "PARAM_SET":
            if mine:
                self.param_protocol.set(msg)
        elif mtype == "REQUEST_DATA_STREAM":
            if mine and self.p.name == ARDUPILOT:
                self.streams.request_data_stream(link, msg)
        elif mtype == "TIMESYNC":
            if msg.tc1 == 0:
                link.encoder.send(mav.MAVLink_timesync_message(int(time.monotonic() * 1e9), msg.ts1))
        elif mtype in ("MISSION_REQUEST_LIST", "MISSION_COUNT", "MISSION_CLEAR_ALL"):
            if mine:
                self.commands.handle_mission(link, msg)
        elif mtype == "PING":
            if msg.target_system == 0:
                link.encoder.send(
                    mav.MAVLink_ping_message(
                        msg.time_usec, msg.seq, msg.get_srcSystem(), msg.get_srcComponent()
                    )
                )
        elif mtype == "SET_MODE" and msg.target_system == self.config.system_id:
            self.commands.handle_set_mode(link, msg)

    # --- offline lock-step use (trace replays, flight.sim.traces): never while start()ed ---------------
    def offline_airborne(self, alt_m: float) -> None:
        """Booted, estimator ready, armed and hovering at alt_m in OFFBOARD (PX4) / GUIDED (ArduPilot)."""
        if self._thread is not None:
            raise RuntimeError("offline use only: the simulator is running")
        self.state.booted = self.state.gps_fix = self.state.position_valid = self.state.home_valid = True
        self.state.truth = replace(self.state.truth, armed=True, down_m=-float(alt_m), time_s=self.state.sim_time_s)
        self.state.airborne_since_arm = self.state.flying = True
        self.modes.set_mode(self.p.mode("OFFBOARD" if self.p.name == PX4 else "GUIDED"))
        self.offline_body_setpoint(0.0, 0.0, 0.0, 0.0)

    def offline_body_setpoint(self, forward_m_s: float, right_m_s: float, down_m_s: float,
                              yawspeed_deg_s: float) -> None:
        """One body-frame velocity + yaw-rate setpoint, as the link sends it (frame and type mask per autopilot)."""
        frame = mav.MAV_FRAME_BODY_NED if self.p.name == PX4 else mav.MAV_FRAME_BODY_OFFSET_NED
        mask = control.IGNORE_POS | control.IGNORE_ACC | control.IGNORE_YAW
        msg = mav.MAVLink_set_position_target_local_ned_message(
            int(self.state.sim_time_s * 1000), 1, 1, frame, mask, 0.0, 0.0, 0.0, forward_m_s, right_m_s, down_m_s,
            0.0, 0.0, 0.0, 0.0, math.radians(yawspeed_deg_s))
        self._setpoints.handle(msg)

    def offline_advance(self, dt_s: float) -> None:
        """Step the simulated time by dt_s (one physics step)."""
        self._step(dt_s)

    def offline_reported(self) -> tuple[float, ...]:
        """(north, east, down, vn, ve, vd, yaw_deg signed, yawspeed) as LOCAL_POSITION_NED / ATTITUDE report it."""
        t = self.snapshot().truth
        yaw = (t.yaw_deg + 180.0) % 360.0 - 180.0
        return (t.north_m, t.east_m, t.down_m, t.vn_m_s, t.ve_m_s, t.vd_m_s, yaw, t.yaw_rate_deg_s)

    # --- scheduled faults ------------------------------------------------------------------------------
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
        elif fault.kind == "refuse_mode":
            self.refuse_mode(fault.arg)


__all__ = ["SetpointRecord", "SimAutopilot", "SimConfig"]
