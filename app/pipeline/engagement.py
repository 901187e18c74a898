"""Engaging and leaving follow: the operator's start, stop and abort, the way out the control loop asks for
(hold, land, rtl), the end-of-run action, and the safe stop every exit path ends in (zero velocity, then hold).
"""
from __future__ import annotations

import logging
import threading
import time

from app.errors import OperatorRefused
from app.pipeline.control import ControlLoop
from app.pipeline.link_events import FOLLOW_STATES, LinkEventMonitor, hold_quietly
from app.pipeline.ports import MissionClock, PipelineLink
from app.pipeline.tracking import TrackingLoop
from app.recording import FlightLog
from app.state import AppState, StateMachine
from flight.control.types import ZERO_CMD, FlightLinkError

log = logging.getLogger(__name__)

S = AppState
# states a stop (safe stop, abort, end of run) leaves for HOLDING
ACTIVE_STATES = (S.FOLLOWING, S.LOST, S.TRACKING, S.AWAITING_TARGET, S.CONNECTED)


class Engagement:
    """The vehicle side of the state machine: what the link is told when follow starts or ends (thread-safe:
    `lock` is the pipeline's control lock; one engage at a time)."""

    def __init__(self, *, link: PipelineLink, sm: StateMachine, lock: threading.RLock, tracking: TrackingLoop,
                 control: ControlLoop, monitor: LinkEventMonitor, flog: FlightLog, clock: MissionClock) -> None:
        self.link = link
        self.sm = sm
        self.lock = lock
        self.tracking = tracking
        self.control = control
        self.monitor = monitor
        self.flog = flog
        self.clock = clock
        self._op_lock = threading.Lock()  # start_follow serialisation
        self.follow_started_wall_s: float | None = None
        self.follow_started_mission_s: float | None = None

    def start_follow(self, reason: str = "operator start") -> None:
        """TRACKING -> FOLLOWING after a dry run of the controller: the one engage rule every door goes through
        (the station's auto-follow and --box, the terminal keys, the web page, MAVLink, a re-acquisition). Each
        refusal raises OperatorRefused (or the autopilot's FlightLinkError) with one plain line, logged as a
        `follow_refused` event in log.jsonl and as a warning on the terminal."""
        with self._op_lock:  # one engage / stop at a time; the control lock is not held while the link engages
            with self.lock:
                if self.sm.state in FOLLOW_STATES:
                    return
                problem = self.engage_problem()
                if problem is not None:
                    raise self._refused(reason, OperatorRefused(problem))
                obs = self.tracking.obs
                try:  # a dry run first: a box or vehicle state the controller refuses must not engage the autopilot
                    self.control.engage(obs, self.clock.now(), dry_run=True)
                except ValueError as exc:
                    raise self._refused(reason, OperatorRefused(f"Follow refused: the controller cannot follow "
                                                                f"from here: {exc}")) from None
            try:
                self.link.start_follow()  # tracking goes on meanwhile (PX4: setpoint priming, then OFFBOARD)
            except FlightLinkError as exc:
                raise self._refused(reason, exc, f"Follow refused by the autopilot: {exc}") from None
            with self.lock:
                newest = self.tracking.obs
                newest = newest if newest is not None and newest.valid else obs
                now = self.clock.now()
                try:
                    self.control.engage(newest, now)
                except ValueError:
                    hold_quietly(self.link)
                    raise
                self.control.engaged(newest, now)
                self.follow_started_wall_s = self.follow_started_wall_s or time.monotonic()
                if self.follow_started_mission_s is None:
                    self.follow_started_mission_s = now
                self.sm.to(S.FOLLOWING, reason)

    def engage_problem(self) -> str | None:
        """Why follow may not start now, in one plain line naming what to do (call under the lock); None when it
        may. The same checks for every door: a connected vehicle, a locked target, a live link, and a box the
        tracker holds with at least the confidence the controller's loss logic needs (score_threshold)."""
        state = self.sm.state
        if state == S.DISCONNECTED:
            return "Follow refused: not connected to the vehicle yet"
        if not self.tracking.locked:
            return ("Follow refused: no target locked; select one first (drag a box on the web page or in "
                    "QGroundControl, `b X,Y,W,H` on the terminal, or --box)")
        if self.monitor.link_lost:
            return "Follow refused: the link to the vehicle is lost (no HEARTBEAT); wait until it is back"
        obs = self.tracking.obs
        if obs is None or not obs.valid:
            return (f"Follow refused: the tracker has no valid box of the target now (state {state.value}); "
                    "wait until it holds the target or select it again")
        threshold = self.control.follow_config.score_threshold
        if obs.score < threshold:
            return (f"Follow refused: the tracker's confidence {obs.score:.2f} is below the loss threshold "
                    f"{threshold:.2f} (control.follow.score_threshold); wait until it holds the target or select "
                    "it again")
        return None

    def _refused(self, reason: str, exc: Exception, text: str | None = None) -> Exception:
        """Log one refusal (log.jsonl event + terminal warning) and hand back the exception to raise."""
        text = text or str(exc)
        self.flog.write({"type": "event", "t_s": self.clock.now(), "event": "follow_refused", "by": reason,
                         "reason": text, "error": str(exc)})
        log.warning("%s (asked by: %s)", text, reason)
        return exc

    def command(self, action: str) -> None:
        """Hold through the link's safe stop (zero velocity, then hold); other actions as the autopilot's mode."""
        if action == "hold":
            self.link.stop_follow()
        else:
            self.link.request_action(action)

    def leave(self, new_state: AppState, reason: str, action: str = "hold") -> None:
        """Stop following (or tracking) with `action`; a failed command is logged, the state changes anyway."""
        with self.lock:
            state = self.sm.state
            try:
                self.command(action)
            except FlightLinkError as exc:
                log.error("%s: %s failed: %s", reason, action, exc)
                self.flog.write({"type": "event", "t_s": self.clock.now(), "event": f"{action}_failed",
                                 "error": str(exc)})
            if state in FOLLOW_STATES or (state == S.TRACKING and new_state != S.TRACKING):
                self.sm.to(new_state, reason)

    def abort(self) -> None:
        """The operator's safe stop now: zero velocity, then hold; never re-engages by itself."""
        with self.lock:
            log.warning("operator abort: safe stop")
            try:
                self.link.send(ZERO_CMD)
                self.control.last_cmd = ZERO_CMD
                self.link.stop_follow()
            except FlightLinkError as exc:
                log.error("abort: %s", exc)
            if self.sm.state in ACTIVE_STATES:
                self.sm.to(S.HOLDING, "operator abort (safe stop)")

    def safe_stop(self, reason: str) -> None:
        """Zero velocity, then hold, attempted fully whatever fails (the way every run that does not end
        normally ends)."""
        try:
            self.link.send(ZERO_CMD)
            self.link.stop_follow()
        except Exception as exc:  # noqa: BLE001 - the safe stop must be attempted fully and never mask the cause
            log.error("safe stop failed: %s", exc)
        if self.sm.state in ACTIVE_STATES:
            self.sm.to(S.HOLDING, reason)

    def end_action(self, action: str) -> None:
        """What the mission does at the end: hold, land, rtl or none (none: the safe stop)."""
        if action == "none":
            self.safe_stop("run ended")
            return
        with self.lock:
            state = self.sm.state
            try:
                self.command(action)
            except FlightLinkError as exc:
                log.error("end action %s failed: %s", action, exc)
            if state in ACTIVE_STATES:
                self.sm.to(S.HOLDING, f"run ended: {action}")
