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
from flight.types import ZERO_CMD, FlightLinkError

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
        """TRACKING -> FOLLOWING after a dry run of the controller; raises (OperatorRefused, FlightLinkError,
        ValueError) when it may not or the autopilot refuses."""
        with self._op_lock:  # one engage / stop at a time; the control lock is not held while the link engages
            with self.lock:
                state = self.sm.state
                if state in FOLLOW_STATES:
                    return
                if not self.tracking.locked:
                    raise OperatorRefused(f"start_follow: no target locked (state {state.value}); select one first")
                if self.monitor.link_lost:
                    raise FlightLinkError("start_follow: the link to the vehicle is lost")
                obs = self.tracking.obs
                if obs is None or not obs.valid:
                    raise OperatorRefused(
                        f"start_follow: the tracker has no valid box of the target now (state {state.value})")
                # a dry run first: a box or vehicle state the controller refuses must not engage the autopilot
                self.control.engage(obs, self.clock.now(), dry_run=True)
            try:
                self.link.start_follow()  # tracking goes on meanwhile (PX4: setpoint priming, then OFFBOARD)
            except FlightLinkError as exc:
                self.flog.write({"type": "event", "t_s": self.clock.now(), "event": "start_follow_refused",
                                 "error": str(exc)})
                log.error("follow refused: %s", exc)
                raise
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
