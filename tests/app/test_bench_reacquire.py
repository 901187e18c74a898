"""The re-acquisition bench's figures from a log (app/bench/reacquire.py): a box held back from the controller is
not following on it; hops while the target is in view are counted as false."""
from __future__ import annotations

from app.bench.reacquire import analyse

TARGET = [100.0, 50.0, 40.0, 20.0]
TWIN = [200.0, 60.0, 40.0, 20.0]


def _frame(t: float, state: str, box, truth, twins=(), **extra) -> dict:
    return {"type": "frame", "t_s": t, "state": state, "box": box, "truth_box": truth,
            "truth_twin_boxes": list(twins), **extra}


def _log(hop_untrusted: bool) -> list[dict]:
    recs = [_frame(0.1 * i, "FOLLOWING", TARGET, TARGET) for i in range(10)]
    recs.append(_frame(1.0, "FOLLOWING", TWIN, None, [TWIN], **({"untrusted": True} if hop_untrusted else {})))
    recs += [_frame(1.0 + 0.1 * i, "LOST", TWIN, None, [TWIN], untrusted=True) for i in range(1, 20)]
    recs += [_frame(3.0 + 0.1 * i, "FOLLOWING", TARGET, TARGET, [TWIN]) for i in range(5)]
    recs += [{"type": "event", "event": "tracker_hop", "t_s": 0.5}, {"type": "event", "event": "tracker_hop",
                                                                     "t_s": 1.01}]
    return recs


def test_a_held_back_box_on_the_twin_is_not_following_it() -> None:
    fig = analyse(_log(hop_untrusted=True))
    assert not fig["wrong"] and fig["reacquired"] and fig["reacquired_s"] == 0.0
    assert analyse(_log(hop_untrusted=False))["wrong"]  # the same box reaching the controller is


def test_hops_while_the_target_is_in_view_are_false_ones() -> None:
    assert analyse(_log(hop_untrusted=True))["false_hops"] == 1
