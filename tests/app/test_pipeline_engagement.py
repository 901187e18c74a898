"""Engaging and leaving follow (app/pipeline/engagement.py): refusals before anything is asked of the autopilot,
the autopilot's refusal logged, and every way out ending in the link's hold."""
from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from app.errors import OperatorRefused
from app.ingest import Frame
from app.pipeline.engagement import Engagement
from app.recording import read_log
from app.state import AppState
from flight.control.types import ZERO_CMD, CommandRejected, FlightLinkError, Observation
from tests.app.test_pipeline_control import _Rig

S = AppState


def _engagement(tmp_path: Path, locked: bool = True) -> tuple[_Rig, Engagement]:
    rig = _Rig(tmp_path)
    for state in (S.CONNECTED, S.AWAITING_TARGET):
        rig.sm.to(state, "test")
    if locked:
        frame = Frame(np.zeros((120, 160, 3), np.uint8), 0, rig.clock.now(), 0.0)
        rig.tracking.adopt(rig.tracking.initialize(frame, (70.0, 50.0, 20.0, 20.0)))
        rig.sm.to(S.TRACKING, "test")
    eng = Engagement(link=rig.link, sm=rig.sm, lock=rig.loop.lock, tracking=rig.tracking, control=rig.loop,
                     monitor=rig.loop.monitor, flog=rig.flog, clock=rig.clock)
    return rig, eng


def _events(rig: _Rig) -> list[dict]:
    rig.flog.close()
    return [r for r in read_log(rig.flog.path) if r.get("type") == "event"]


def test_start_follow_engages_the_controller_and_the_autopilot(tmp_path: Path) -> None:
    rig, eng = _engagement(tmp_path)
    eng.start_follow("operator start")
    assert rig.sm.state == S.FOLLOWING and rig.link.calls == ["start_follow"]
    assert eng.follow_started_mission_s is not None and eng.follow_started_wall_s is not None
    assert rig.loop.obs_used is rig.tracking.obs  # the next step waits for a newer observation
    eng.start_follow()  # already following: nothing more asked of the autopilot
    assert rig.link.calls == ["start_follow"]


@pytest.mark.parametrize(
    ("why", "error", "fragment"),
    [
        ("not locked", OperatorRefused, "no target locked"),
        ("link lost", OperatorRefused, "link to the vehicle is lost"),
        ("no valid box", OperatorRefused, "no valid box"),
        ("low score", OperatorRefused, "confidence 0.08 is below the loss threshold 0.30"),
    ],
)
def test_start_follow_is_refused_before_the_autopilot_is_asked(tmp_path: Path, why, error, fragment) -> None:
    rig, eng = _engagement(tmp_path, locked=why != "not locked")
    if why == "link lost":
        rig.link.events.link_lost.set()
    if why == "no valid box":
        rig.tracking.obs = Observation((0.0, 0.0, 0.0, 0.0), 0.0, 0.0, valid=False)
    if why == "low score":  # what the web page's Follow was once accepted at, to go LOST 26 ms later
        assert rig.loop.follow_config.score_threshold == pytest.approx(0.30)
        rig.tracking.obs = Observation((0.4, 0.4, 0.1, 0.1), 0.08, 0.0)
    with pytest.raises(error, match=fragment):
        eng.start_follow("web")
    assert rig.link.calls == [] and rig.sm.state != S.FOLLOWING
    refused = _events(rig)
    assert [e["event"] for e in refused] == ["follow_refused"]  # every refusal is in log.jsonl, with its door
    assert refused[0]["by"] == "web" and fragment in refused[0]["reason"]
    assert refused[0]["reason"].startswith("Follow refused: ")  # plain words, not "start_follow: ..."


def test_every_door_gets_the_same_refusal_text(tmp_path: Path) -> None:
    texts = set()
    for door in ("auto-follow after lock-on", "operator start", "terminal", "target re-acquired"):
        rig, eng = _engagement(tmp_path / door.replace(" ", "_"))
        rig.tracking.obs = Observation((0.4, 0.4, 0.1, 0.1), 0.1, 0.0)
        with pytest.raises(OperatorRefused) as info:
            eng.start_follow(door)
        texts.add(str(info.value))
    assert len(texts) == 1


def test_an_autopilot_refusal_is_logged_and_raised(tmp_path: Path) -> None:
    rig, eng = _engagement(tmp_path)
    rig.link.refuse = True
    with pytest.raises(CommandRejected):
        eng.start_follow()
    assert rig.sm.state == S.TRACKING
    events = _events(rig)
    assert [e["event"] for e in events] == ["follow_refused"]
    assert events[0]["reason"].startswith("Follow refused by the autopilot: ")


def test_leaving_follow_changes_state_even_when_the_command_fails(tmp_path: Path) -> None:
    rig, eng = _engagement(tmp_path)
    eng.start_follow()

    def refuse(action: str) -> None:
        raise FlightLinkError("RTL denied")

    rig.link.request_action = refuse
    eng.leave(S.HOLDING, "target lost", action="rtl")
    assert rig.sm.state == S.HOLDING
    assert [e["event"] for e in _events(rig)] == ["rtl_failed"]


def test_abort_sends_zero_then_holds(tmp_path: Path) -> None:
    rig, eng = _engagement(tmp_path)
    eng.start_follow()
    eng.abort()
    assert rig.link.sent[-1] == ZERO_CMD and rig.loop.last_cmd == ZERO_CMD
    assert rig.link.calls[-1] == "stop_follow" and rig.sm.state == S.HOLDING


def test_the_safe_stop_is_attempted_fully_and_never_raises(tmp_path: Path) -> None:
    rig, eng = _engagement(tmp_path)
    eng.start_follow()

    def dead(cmd) -> None:
        raise OSError("socket closed")

    rig.link.send = dead
    eng.safe_stop("error: boom")
    assert rig.sm.state == S.HOLDING and rig.sm.reason == "error: boom"


@pytest.mark.parametrize(("action", "call"), [("hold", "stop_follow"), ("land", "land"), ("rtl", "rtl"),
                                              ("none", "stop_follow")])
def test_the_end_action(tmp_path: Path, action: str, call: str) -> None:
    rig, eng = _engagement(tmp_path)
    eng.start_follow()
    eng.end_action(action)
    assert rig.link.calls[-1] == call and rig.sm.state == S.HOLDING
    if action == "none":
        assert rig.link.sent[-1] == ZERO_CMD  # none: the safe stop
