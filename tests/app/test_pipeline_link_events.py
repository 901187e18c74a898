"""Pilot takeover and link loss while following (app/pipeline/link_events.py), each handled once."""
from __future__ import annotations

import time

import pytest

from app.pipeline.link_events import LinkEventMonitor, hold_quietly
from app.state import AppState, StateMachine
from flight.control.types import FlightLinkError
from tests.app.test_app_pipeline import FakeLink

S = AppState


def _sm(state: AppState) -> StateMachine:
    sm = StateMachine(lambda: 0.0)
    for step in (S.CONNECTED, S.AWAITING_TARGET, S.TRACKING, S.FOLLOWING, S.LOST):
        sm.to(step, "test")
        if step == state:
            break
    assert sm.state == state
    return sm


@pytest.mark.parametrize(
    ("state", "handled", "after"),
    [
        (S.FOLLOWING, True, S.DISENGAGED),
        (S.LOST, True, S.DISENGAGED),
        (S.TRACKING, False, S.TRACKING),  # not commanding: nothing to give back
    ],
)
def test_pilot_takeover_disengages_once_while_following(state, handled, after) -> None:
    link = FakeLink()
    sm = _sm(state)
    monitor = LinkEventMonitor(link, sm)
    assert not monitor.pilot_took_over(state)  # no event yet
    link.events.pilot_takeover.set()
    assert monitor.pilot_took_over(state) == handled
    assert sm.state == after
    if handled:
        assert "POSCTL" in sm.reason and "will not re-engage" in sm.reason
        assert not monitor.pilot_took_over(state)  # once per engagement
        monitor.rearm()
        assert monitor.pilot_took_over(state)


def test_link_loss_holds_once_and_asks_the_link_to_hold_on_its_own_thread() -> None:
    link = FakeLink()
    sm = _sm(S.FOLLOWING)
    monitor = LinkEventMonitor(link, sm)
    assert not monitor.link_down() and not monitor.link_lost
    link.events.link_lost.set()
    assert monitor.link_down() and monitor.link_lost
    assert sm.state == S.HOLDING and "link lost" in sm.reason
    deadline = time.monotonic() + 5.0
    while "stop_follow" not in link.calls and time.monotonic() < deadline:
        time.sleep(0.01)
    assert link.calls == ["stop_follow"]
    assert monitor.link_down()  # still down: the tick still ends, without a second hold
    time.sleep(0.05)
    assert link.calls == ["stop_follow"]


def test_a_failing_hold_is_logged_not_raised(caplog) -> None:
    class DeadLink(FakeLink):
        def stop_follow(self) -> None:
            raise FlightLinkError("no heartbeat")

    hold_quietly(DeadLink())
    assert any("failsafe applies" in r.getMessage() for r in caplog.records)
