"""The application's state machine: DISCONNECTED -> CONNECTED -> AWAITING_TARGET -> TRACKING -> FOLLOWING,
with LOST, HOLDING and DISENGAGED (pilot takeover). Every transition is recorded with its reason.
"""
from __future__ import annotations

import enum
import logging
import threading
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass

from app.errors import StateError

log = logging.getLogger(__name__)


class AppState(str, enum.Enum):
    DISCONNECTED = "DISCONNECTED"
    CONNECTED = "CONNECTED"
    AWAITING_TARGET = "AWAITING_TARGET"
    TRACKING = "TRACKING"  # locked on, not commanding
    FOLLOWING = "FOLLOWING"  # commanding the vehicle
    LOST = "LOST"  # following, target not seen: coasting / hovering per the controller
    HOLDING = "HOLDING"  # stopped commanding, the autopilot holds (after stop, lost action, stall, link loss)
    DISENGAGED = "DISENGAGED"  # the pilot took over; never re-engaged by the application


S = AppState
# allowed transitions; anything else is a programming error (raised, so it ends in the safe stop)
ALLOWED: dict[AppState, set[AppState]] = {
    S.DISCONNECTED: {S.CONNECTED},
    S.CONNECTED: {S.AWAITING_TARGET, S.DISCONNECTED, S.HOLDING, S.DISENGAGED},
    S.AWAITING_TARGET: {S.TRACKING, S.DISCONNECTED, S.HOLDING, S.DISENGAGED},
    S.TRACKING: {S.FOLLOWING, S.AWAITING_TARGET, S.DISCONNECTED, S.HOLDING, S.DISENGAGED, S.TRACKING},
    S.FOLLOWING: {S.LOST, S.HOLDING, S.DISENGAGED, S.TRACKING, S.AWAITING_TARGET, S.DISCONNECTED},
    S.LOST: {S.FOLLOWING, S.HOLDING, S.DISENGAGED, S.TRACKING, S.AWAITING_TARGET, S.DISCONNECTED},
    S.HOLDING: {S.TRACKING, S.AWAITING_TARGET, S.FOLLOWING, S.DISENGAGED, S.DISCONNECTED, S.HOLDING},
    S.DISENGAGED: {S.TRACKING, S.AWAITING_TARGET, S.FOLLOWING, S.DISCONNECTED, S.DISENGAGED},
}




@dataclass(frozen=True)
class Transition:
    time_s: float
    from_state: AppState
    to_state: AppState
    reason: str


class StateMachine:
    """Thread-safe current state plus a transition log; listeners are called outside the lock."""

    def __init__(self, clock: Callable[[], float]) -> None:
        self._clock = clock
        self._state = AppState.DISCONNECTED
        self._reason = "start"
        self._lock = threading.Lock()
        # the latest transitions (for the web page and tests); all of them are in the flight log
        self.transitions: deque[Transition] = deque(maxlen=1000)
        self._listeners: list[Callable[[Transition], None]] = []

    @property
    def state(self) -> AppState:
        with self._lock:
            return self._state

    @property
    def reason(self) -> str:
        with self._lock:
            return self._reason

    def add_listener(self, callback: Callable[[Transition], None]) -> None:
        self._listeners.append(callback)

    def to(self, new: AppState, reason: str) -> Transition | None:
        """Move to `new` (no-op when already there with no re-entry allowed). Returns the transition or None."""
        with self._lock:
            old = self._state
            if new == old and new not in ALLOWED[old]:
                return None
            if new not in ALLOWED[old]:
                raise StateError(f"transition {old.value} -> {new.value} not allowed ({reason})")
            self._state = new
            self._reason = reason
            tr = Transition(self._clock(), old, new, reason)
            self.transitions.append(tr)
        log.info("state %s -> %s: %s", old.value, new.value, reason)
        for cb in list(self._listeners):
            try:
                cb(tr)
            except Exception:
                log.exception("state listener failed")
        return tr


__all__ = ["ALLOWED", "AppState", "StateError", "StateMachine", "Transition"]
