"""The link-event monitor: what the pipeline does when the pilot takes over or the link to the vehicle is lost
while following. Each is handled once per engagement; neither ever re-engages by itself.
"""
from __future__ import annotations

import logging
import threading

from app.pipeline.ports import PipelineLink
from app.state import AppState, StateMachine
from flight.control.types import FlightLinkError

log = logging.getLogger(__name__)

FOLLOW_STATES = (AppState.FOLLOWING, AppState.LOST)


def hold_quietly(link: PipelineLink) -> None:
    """The link's hold (zero velocity, then hold); a failure is logged: the autopilot's own failsafe applies."""
    try:
        link.stop_follow()
    except FlightLinkError as exc:
        log.warning("hold after link loss: %s (the autopilot's own failsafe applies)", exc)


class LinkEventMonitor:
    """Turns the link's events into state changes: pilot takeover -> DISENGAGED, link lost -> HOLDING (and the
    hold asked for on a thread of its own, so that a dead link cannot block the control loop)."""

    def __init__(self, link: PipelineLink, sm: StateMachine) -> None:
        self.link = link
        self.sm = sm
        self.takeover_handled = False
        self.link_lost_handled = False

    @property
    def link_lost(self) -> bool:
        return self.link.events.link_lost.is_set()

    def rearm(self) -> None:
        """A new engagement: each event is handled again."""
        self.takeover_handled = False
        self.link_lost_handled = False

    def pilot_took_over(self, state: AppState) -> bool:
        """True (once, while following) when the pilot took the vehicle: the state is then DISENGAGED."""
        if not self.link.events.pilot_takeover.is_set() or self.takeover_handled or state not in FOLLOW_STATES:
            return False
        self.takeover_handled = True
        mode = self.link.stats().get("takeover_mode")
        self.sm.to(AppState.DISENGAGED, f"pilot takeover (mode {mode}); follow will not re-engage by itself")
        return True

    def link_down(self) -> bool:
        """True while the link is lost (following): the first time, HOLDING and the hold on its own thread."""
        if not self.link_lost:
            return False
        if not self.link_lost_handled:
            self.link_lost_handled = True
            self.sm.to(AppState.HOLDING, "link lost: stopped commanding; resume only by operator start")
            threading.Thread(target=hold_quietly, args=(self.link,), name="link-lost-stop", daemon=True).start()
        return True
