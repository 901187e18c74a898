"""A new operator's first hour (issue 26), the terminal: `fly` without a ground station picks the target from the
terminal (`b X,Y,W,H`, `b` alone for the centre), accepts or rejects a re-acquisition candidate (`y` / `n`), and
with no operator attached at all a `confirm` candidate is logged once instead of waiting for an answer."""
from __future__ import annotations

import logging

import pytest

from app.run import fly
from tests.app.test_pipeline_reacquire import FRAME, _events, _lose, _run, _unit


class _Pipe:
    """The calls the console makes, recorded."""

    def __init__(self) -> None:
        self.calls: list[tuple] = []

        class _Tracking:
            frame_size_px = (640, 360)

        self.tracking = _Tracking()

    def select_target(self, box_norm) -> None:
        self.calls.append(("select_target", tuple(round(v, 4) for v in box_norm)))

    def start_follow(self, reason: str = "operator start") -> None:
        self.calls.append(("start_follow", reason))

    def decide_reacquire(self, accept: bool, by: str = "operator") -> None:
        self.calls.append(("decide_reacquire", accept, by))

    def stop(self) -> None:
        self.calls.append(("stop",))


def test_the_terminal_selects_a_target_in_pixels_normalized_or_the_centre() -> None:
    pipe = _Pipe()
    assert fly.terminal_command(pipe, "b 320,180,64,36\n")
    assert fly.terminal_command(pipe, "b 0.1,0.2,0.3,0.4n\n")
    assert fly.terminal_command(pipe, "b\n")
    assert pipe.calls == [("select_target", (0.5, 0.5, 0.1, 0.1)), ("select_target", (0.1, 0.2, 0.3, 0.4)),
                          ("select_target", fly.CENTRE_BOX_NORM)]
    with pytest.raises(ValueError, match="X,Y,W,H"):
        fly.terminal_command(pipe, "b 1,2,3\n")


def test_the_terminal_follows_answers_a_candidate_and_quits() -> None:
    pipe = _Pipe()
    for line in ("f", "y", "n"):
        assert fly.terminal_command(pipe, line + "\n")
    assert not fly.terminal_command(pipe, "q\n")
    assert pipe.calls == [("start_follow", "terminal"), ("decide_reacquire", True, "terminal"),
                          ("decide_reacquire", False, "terminal"), ("stop",)]
    assert "b X,Y,W,H" in fly.TERMINAL_HELP and "y / n" in fly.TERMINAL_HELP


def test_confirm_with_no_operator_attached_logs_the_candidate_once(tmp_path, caplog) -> None:
    unit, tracker, flog = _unit(tmp_path, "confirm")
    unit.operator_attached = False
    _lose(unit, hold=True)
    tracker.visible = True
    with caplog.at_level(logging.INFO, logger="app.pipeline.reacquire"):
        assert not any(_run(unit, 20)) and tracker.resumed == []
    assert unit.pending is None and unit.candidate((160, 90), 3.0) is None  # nothing waits for an answer
    events = _events(flog)
    assert [e["event"] for e in events] == ["reacquire_proposal", "reacquire_decision"]
    assert events[1]["decision"] == "logged" and events[1]["by"] == "no operator attached"
    lines = [r.getMessage() for r in caplog.records if "candidate" in r.getMessage()]
    assert len(lines) == 1 and "no operator is attached" in lines[0] and "confirm within" not in lines[0]
    assert FRAME is not None
