"""The backend-independent flight link: fixed-rate setpoint sender, stale-command decay, link loss, safe stop.

`connect(url, autopilot=..., backend=...)` opens a MAVSDK or pymavlink backend and wraps it in a FlightLink.
Settings are `flight.link.config.LinkConfig`; URLs `flight.link.endpoint`; the backend seam `flight.link.backend`.
"""
from __future__ import annotations

import dataclasses
import logging
import math
import threading
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

from flight.control.checks import check_choice, check_range
from flight.control.gimbal import GimbalCmd, GimbalInfo
from flight.control.history import StateHistory
from flight.control.types import (
    ZERO_CMD,
    CommandRejected,
    FlightMode,
    LinkLost,
    LinkTimeout,
    VehicleState,
    VelocityBodyCmd,
)
from flight.link.backend import ConnectProgress, LinkBackend
from flight.link.config import LinkConfig, clamp_command
from flight.link.gimbal_link import GimbalChannel
from flight.link.phase_lock import PhaseLock

log = logging.getLogger(__name__)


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
        # a zero (hover) handed after motion and not sent yet; a command handed meanwhile waits in _after_zero
        self._zero_unsent = False
        self._after_zero: VelocityBodyCmd | None = None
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
        self._dropped_while_stopping = 0  # send() calls refused during a safe stop
        self._last_send_time_s = math.nan
        self._last_sent_cmd: VelocityBodyCmd | None = None
        self._send_times: deque[float] = deque(maxlen=8192)
        self._stop_threads = threading.Event()
        self._wake = threading.Event()  # wakes the sender early (takeover: stop the library's re-send now)
        self._fresh_cmd = False  # send() stored a command the sender has not sent yet (send_on_new_command)
        period_s = 1.0 / self.config.setpoint_rate_hz
        self._phase_lock = (PhaseLock(period_s, margin_s=self.config.phase_margin_ms / 1000.0)
                            if self.config.phase_lock else None)
        self._sender: threading.Thread | None = None
        self._gimbal = GimbalChannel(backend, clock, self.config.command_timeout_s)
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
                                # sent now; the floor restarts 1.25 periods on (no floor tick doubling a per-frame stream)
                                self.tick(now)
                                failures = 0
                                next_s = now + 1.25 * period_s
                            else:
                                if fresh:  # too soon after the last send: it goes out at the cap's time
                                    next_s = min(next_s, last + min_gap_s)
                                self.tick(now, send=False)
                        continue
                    if self.tick(now) is not None and self._phase_lock is not None:
                        with self._lock:
                            next_s += self._phase_lock.correction_s(now)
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
            self._gimbal.send_due(now_s)
            if cmd.is_zero():
                self._zero_unsent = False
                if self._after_zero is not None:  # the command handed after the hover: the next send
                    self._latest_cmd, self._after_zero = self._after_zero, None
                    if self.config.send_on_new_command:
                        self._fresh_cmd = True
                        self._wake.set()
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
        when `send_on_new_command` (never faster than max_setpoint_rate_hz), else at its next tick.
        Dropped (counted) while a safe stop or an operator action is leaving follow: its zeros stand."""
        clamped, changed = clamp_command(cmd, self.config)
        with self._lock:
            if self._phase == _Phase.STOPPING:
                # The safe stop owns the stream until the hold mode is in: a command from a control loop that
                # has not stopped yet must never replace its zero velocity.
                self._dropped_while_stopping += 1
                log.debug("command while stopping dropped: %s", clamped)
                return
            if changed:
                self._clamped += 1
                log.debug("command clamped: %s -> %s", cmd, clamped)
            if self._zero_unsent and not clamped.is_zero():
                # A hover the vehicle has not been sent yet is never coalesced away: it goes out first, this
                # command at the next send (else the vehicle would see motion -> new motion, no stop between).
                self._after_zero = clamped
            else:
                self._latest_cmd = clamped
                self._after_zero = None
                last = self._last_sent_cmd
                self._zero_unsent = clamped.is_zero() and (last is None or not last.is_zero())
            self._latest_cmd_time_s = self._clock()
            if self._phase_lock is not None and self._phase in _STREAMING:
                self._phase_lock.arrived(self._latest_cmd_time_s)
            self._decaying = False
            wake = self.config.send_on_new_command and self._phase in _STREAMING
            if wake:
                self._fresh_cmd = True
        if wake:
            self._wake.set()

    @property
    def gimbal(self) -> GimbalInfo | None:
        """The gimbal manager found at connect, or None (none, or a backend without gimbal support)."""
        return self._gimbal.info()

    def send_gimbal(self, cmd: GimbalCmd) -> bool:
        """A gimbal setpoint streamed while following (flight.link.gimbal_link); False: fixed mount (none, refused)."""
        return self.following and self._gimbal.command(cmd)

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
        check_range("arm_and_takeoff.alt_m", alt_m, 0.5, 500.0)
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
            self._zero_unsent, self._after_zero = False, None
            sent_before = self._setpoints_sent
            if self._phase_lock is not None:
                self._phase_lock.reset()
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
            self._zero_unsent, self._after_zero = False, None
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
            self._gimbal.release()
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
        check_choice("request_action.action", action, sorted(modes))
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
            now = self._clock()
            newest = oldest = math.nan
            sent = 0
            for t in reversed(self._send_times):  # the last 2 s only (status panels call this every frame)
                if now - t > 2.0:
                    break
                newest = t if sent == 0 else newest
                oldest, sent = t, sent + 1
            rate_hz = (sent - 1) / (newest - oldest) if sent >= 2 and newest > oldest else 0.0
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
                "dropped_while_stopping": self._dropped_while_stopping,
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
                "phase_locked": None if self._phase_lock is None else self._phase_lock.locked,
                **self._gimbal.stats(),
            }

    def send_times(self) -> list[float]:
        """Clock times of the most recent setpoint transmissions (for benchmarks)."""
        with self._lock:
            return list(self._send_times)
