"""Re-acquisition in the application (app/pipeline/reacquire.py) with a fake search tracker: when the search runs
(LOST, the lost-target hold; never after an operator stop, a takeover or another hold), what auto / confirm / off
do with a proposal, the operator's decision and its timeout, the log events and counts; and the world's
re-acquisition scenes (look-away, same-kind twins)."""
from __future__ import annotations

import json
import threading
import time

import numpy as np
import pytest

from app.config import WorldSection
from app.pipeline.reacquire import ReacquireUnit
from app.recording import FlightLog
from app.state import AppState, Transition
from app.world.scene import SyntheticWorld
from flight.control.follow_config import FollowConfig
from flight.control.types import CameraModel
from flight.sim.vehicle import VehicleTruth
from tracker.inference import SearchHit
from tracker.reacquire import ReacquireConfig
from tracker.types import BoxXYWH, TrackResult

S = AppState
FRAME = np.zeros((90, 160, 3), np.uint8)
TARGET = BoxXYWH(100.0, 40.0, 12.0, 10.0)


class FakeSearchTracker:
    """Finds the target at TARGET while `visible`, with the template check `verification`."""

    def __init__(self) -> None:
        self.visible = False
        self.verification = 0.95
        self.resumed: list[BoxXYWH] = []

    def search(self, frame_bgr, center_xy, target_wh, crop_scale=1.0, top_k=3) -> list[SearchHit]:
        if not self.visible:
            return []
        return [SearchHit(TARGET, 0.9, self.verification, self.verification)]

    def search_crop_px(self, target_wh, crop_scale=1.0) -> float:
        return 60.0 * crop_scale

    def resume(self, frame_bgr, box_xywh) -> None:
        self.resumed.append(BoxXYWH.from_any(box_xywh))


def _unit(tmp_path, policy: str, timeout_s: float = 10.0) -> tuple[ReacquireUnit, FakeSearchTracker, FlightLog]:
    tracker = FakeSearchTracker()
    flog = FlightLog(tmp_path / "log.jsonl")
    unit = ReacquireUnit(tracker, policy, ReacquireConfig(confirm_frames=3), flog, lambda: 0.0, 0.5,
                         timeout_s=timeout_s)
    unit.note(TrackResult(BoxXYWH(60.0, 40.0, 12.0, 10.0), 0.9, 1, verification=0.95), S.FOLLOWING, 0.0)
    return unit, tracker, flog


def _lose(unit: ReacquireUnit, hold: bool = False) -> None:
    unit.on_transition(Transition(1.0, S.FOLLOWING, S.LOST, "COASTING: target not seen"))
    if hold:
        unit.on_transition(Transition(11.0, S.LOST, S.HOLDING, "target lost for 10.0 s: hold"))


def _events(flog: FlightLog) -> list[dict]:
    flog.close()
    return [r for r in (json.loads(line) for line in flog.path.read_text().splitlines()) if r.get("type") == "event"]


def _run(unit: ReacquireUnit, frames: int, t0: float = 2.0) -> list[bool]:
    return [unit.step(FRAME, t0 + i / 30.0) for i in range(frames)]


def test_lost_target_config_has_the_policy_with_confirm_by_default() -> None:
    assert FollowConfig().lost.reacquire == "confirm"
    assert FollowConfig.from_dict({"lost": {"reacquire": "auto"}}).lost.reacquire == "auto"
    with pytest.raises(ValueError, match="lost.reacquire"):
        FollowConfig.from_dict({"lost": {"reacquire": "sometimes"}})


def test_auto_takes_the_candidate_after_n_frames_and_logs_it(tmp_path) -> None:
    unit, tracker, flog = _unit(tmp_path, "auto")
    assert _run(unit, 5) == [False] * 5  # not lost: no search
    _lose(unit)
    assert _run(unit, 3) == [False] * 3 and unit.searching  # searching, nothing in view
    tracker.visible = True
    taken = _run(unit, 3, t0=3.0)
    assert taken == [False, False, True] and tracker.resumed == [TARGET]
    assert not unit.engage_wanted  # from LOST the controller's own rule resumes following
    events = _events(flog)
    assert [e["event"] for e in events] == ["reacquire_proposal", "reacquire_decision"]
    assert events[1]["decision"] == "accepted" and events[1]["by"] == "auto" and events[1]["frames_held"] == 3
    assert unit.summary()["accepted"] == 1 and unit.summary()["proposals"] == 1


def test_auto_from_the_lost_target_hold_asks_the_pipeline_to_re_engage(tmp_path) -> None:
    unit, tracker, _ = _unit(tmp_path, "auto")
    _lose(unit, hold=True)
    tracker.visible = True
    assert _run(unit, 3)[-1] and unit.engage_wanted


@pytest.mark.parametrize("after", [
    Transition(11.0, S.LOST, S.HOLDING, "operator stop"),
    Transition(11.0, S.LOST, S.HOLDING, "video stalled for 3.0 s: holding"),
    Transition(11.0, S.LOST, S.DISENGAGED, "pilot took over"),
    Transition(11.0, S.LOST, S.FOLLOWING, "target re-acquired"),
])
def test_no_search_after_a_stop_a_takeover_another_hold_or_recovery(tmp_path, after) -> None:
    unit, tracker, _ = _unit(tmp_path, "auto")
    _lose(unit)
    unit.on_transition(after)
    tracker.visible = True
    assert _run(unit, 6) == [False] * 6 and tracker.resumed == [] and not unit.searching


def test_an_operator_stop_while_holding_ends_the_search(tmp_path) -> None:
    unit, tracker, _ = _unit(tmp_path, "auto")
    _lose(unit, hold=True)
    unit.cancel()  # Pipeline.stop_follow / abort / clear_target
    tracker.visible = True
    assert not any(_run(unit, 6)) and tracker.resumed == []


def test_off_logs_each_candidate_once_and_never_takes_it(tmp_path) -> None:
    unit, tracker, flog = _unit(tmp_path, "off")
    _lose(unit, hold=True)
    tracker.visible = True
    assert not any(_run(unit, 20)) and tracker.resumed == []
    events = _events(flog)
    assert [e["event"] for e in events] == ["reacquire_proposal", "reacquire_decision"]
    assert events[1]["decision"] == "logged"


def test_confirm_waits_for_the_operator_then_accept_takes_it(tmp_path) -> None:
    unit, tracker, flog = _unit(tmp_path, "confirm")
    _lose(unit, hold=True)
    with pytest.raises(ValueError, match="no re-acquisition candidate"):
        unit.decide(True, "web")
    tracker.visible = True
    assert not any(_run(unit, 10)) and tracker.resumed == []
    cand = unit.candidate((160, 90), 3.0)
    assert cand is not None and cand["box_norm"] == pytest.approx([100 / 160, 40 / 90, 12 / 160, 10 / 90])
    unit.decide(True, "web")
    assert unit.step(FRAME, 3.1) and tracker.resumed == [TARGET] and unit.engage_wanted
    assert unit.candidate((160, 90), 3.1) is None
    decision = _events(flog)[-1]
    assert decision["decision"] == "accepted" and decision["by"] == "web"


def test_confirm_rejected_ends_the_search_for_this_loss(tmp_path) -> None:
    unit, tracker, flog = _unit(tmp_path, "confirm")
    _lose(unit, hold=True)
    tracker.visible = True
    _run(unit, 4)
    unit.decide(False, "web")
    assert not any(_run(unit, 10, t0=3.0)) and tracker.resumed == [] and unit.pending is None
    assert _events(flog)[-1]["decision"] == "rejected" and unit.summary()["rejected"] == 1


def test_confirm_expires_then_the_search_goes_on(tmp_path) -> None:
    unit, tracker, _ = _unit(tmp_path, "confirm", timeout_s=1.0)
    _lose(unit, hold=True)
    tracker.visible = True
    _run(unit, 4)
    assert unit.pending is not None
    unit.step(FRAME, 10.0)  # past the timeout
    assert unit.pending is None and unit.summary()["expired"] == 1
    _run(unit, 4, t0=10.1)
    assert unit.pending is not None and unit.summary()["proposals"] == 2  # proposed afresh


def test_a_weak_template_check_is_not_proposed(tmp_path) -> None:
    unit, tracker, _ = _unit(tmp_path, "auto")
    _lose(unit)
    tracker.visible, tracker.verification = True, 0.5  # below verify_min
    assert not any(_run(unit, 10)) and unit.summary()["proposals"] == 0


def test_a_tracker_without_search_is_never_searched_with(tmp_path) -> None:
    unit = ReacquireUnit(object(), "auto", ReacquireConfig(), FlightLog(tmp_path / "log.jsonl"), lambda: 0.0, 0.5)
    unit.on_transition(Transition(1.0, S.FOLLOWING, S.LOST, "lost"))
    assert not unit.step(FRAME, 1.0) and unit.summary()["supported"] is False


CAM = CameraModel(width_px=160, height_px=90)


TRUTH = VehicleTruth(time_s=0.0, down_m=-12.0, armed=True)


def _world(**scenes: object) -> SyntheticWorld:
    world = SyntheticWorld(WorldSection(seed=3, distractors=0, extent_m=120, px_per_m=4, **scenes), CAM)
    world.release_target(0.0)
    return world


def test_world_look_away_takes_the_target_out_of_frame_for_its_stretch() -> None:
    world = _world(look_away=[{"start_s": 1.0, "duration_s": 2.0, "yaw_deg": 70.0}])
    truth = TRUTH
    assert world.render(truth, 0.5)[1]["box"] is not None
    assert world.look_away_deg(2.0) == 70.0 and world.render(truth, 2.0)[1]["box"] is None
    assert world.look_away_deg(3.5) == 0.0 and world.render(truth, 3.5)[1]["box"] is not None


def test_world_twin_of_the_same_kind_appears_beside_the_target_for_its_stretch() -> None:
    world = _world(twins=[{"start_s": 1.0, "duration_s": 2.0, "right_m": 5.0}])
    truth = TRUTH
    assert world.render(truth, 0.5)[1]["twin_boxes"] == []
    _, info = world.render(truth, 2.0)
    assert len(info["twin_boxes"]) == 1 and world.twins[0][2].kind == world.target_kind
    assert world.twins[0][2].color_bgr != world.target_color
    assert world.render(truth, 3.5)[1]["twin_boxes"] == []


def _result(verification: float, t: float, score: float = 0.9) -> TrackResult:
    return TrackResult(BoxXYWH(60.0, 40.0, 12.0, 10.0), score, 1, timestamp_s=t, verification=verification)


def test_a_template_check_that_falls_while_following_is_a_loss(tmp_path) -> None:
    unit, _, _ = _unit(tmp_path, "auto")
    for i in range(30):  # the follow's own level 0.95
        assert unit.trusts(_result(0.95, i / 30.0))
        unit.note(_result(0.95, i / 30.0), S.FOLLOWING, i / 30.0)
    # the tracker hops onto a look-alike: score still high, check 0.7 (more than LOSS_VERIFY_DROP below)
    verdicts = [unit.trusts(_result(0.7, 1.0 + i / 30.0)) for i in range(20)]
    assert verdicts[0] and not verdicts[-1]


def _follow_checks(unit: ReacquireUnit, checks: list[float], t0: float = 0.0) -> list[bool]:
    """Each check in turn at 30 fps while following, noted when trusted (as the pipeline does)."""
    verdicts = []
    for i, v in enumerate(checks):
        t = t0 + i / 30.0
        verdicts.append(unit.trusts(_result(v, t)))
        if verdicts[-1]:
            unit.note(_result(v, t), S.FOLLOWING, t)
    return verdicts


def test_a_target_whose_look_changes_slowly_is_followed_and_a_step_down_after_it_is_still_a_loss(tmp_path) -> None:
    # an orbit: the car's far side matches the first frame's template less and less (the demo: 0.93 -> 0.58 over
    # 20 s); against the follow's whole median (0.75 here) the loss rule ended that follow after 3 s
    unit, _, _ = _unit(tmp_path, "auto")
    slow = list(np.linspace(0.93, 0.58, 600))
    assert all(_follow_checks(unit, slow))
    assert unit.reference_verification() == pytest.approx(0.60, abs=0.02)  # the last 0.5-2 s, not the whole follow
    # then the tracker slides onto the occluder: the check steps down by 0.15 and stays there
    verdicts = _follow_checks(unit, [0.45] * 20, t0=20.0)
    assert verdicts[0] and not any(verdicts[8:])  # the window's median is under within 0.3 s


def test_the_reference_check_is_the_whole_follow_until_its_span_fills(tmp_path) -> None:
    unit, _, _ = _unit(tmp_path, "auto")  # one check 0.95 at t 0
    assert unit.reference_verification() == 0.95
    _follow_checks(unit, [0.9] * 4, t0=0.5)
    assert unit.reference_verification() == 0.9  # five checks: their median
    # checks arriving only every 0.6 s (a slow tracker): never REF_MIN_CHECKS in the span, so all of them
    sparse = [0.5 + 0.04 * i for i in range(10)]
    for i, v in enumerate(sparse):
        unit.note(_result(v, 1.0 + 0.6 * i), S.FOLLOWING, 1.0 + 0.6 * i)
    assert unit.reference_verification() == pytest.approx(float(np.median([0.95, 0.9, 0.9, 0.9, 0.9, *sparse])))


def test_untrusted_or_lost_results_never_move_the_reference(tmp_path) -> None:
    unit, _, _ = _unit(tmp_path, "auto")
    _follow_checks(unit, [0.9] * 90)
    unit.note(_result(0.2, 3.0), S.LOST, 3.0)
    unit.note(_result(0.2, 3.1, score=0.1), S.FOLLOWING, 3.1)  # under the score threshold
    assert unit.reference_verification() == 0.9


def test_while_lost_only_results_passing_the_template_check_reach_the_controller(tmp_path) -> None:
    unit, tracker, _ = _unit(tmp_path, "auto")
    _lose(unit)
    assert not unit.trusts(_result(0.6, 2.0))  # the reference 0.95 less verify_margin 0.12 = 0.83
    assert unit.trusts(_result(0.9, 2.1))
    tracker.visible, tracker.verification = True, 0.95
    assert _run(unit, 3)[-1]
    assert unit.trusts(_result(0.9, 2.2))  # after a taken proposal the resumed tracker is trusted ...
    assert not unit.trusts(_result(0.3, 2.25))  # ... while it passes the proposal's own check (0.83)
    unit.on_transition(Transition(4.0, S.LOST, S.FOLLOWING, "re-acquired"))
    assert unit.trusts(_result(0.95, 4.0))
    assert unit.trusts(_result(0.7, 4.5))  # past the probation: one frame's dip is the median window's to judge


# --- the hop detector and the look-alike it leaves behind ---------------------------------------------------
def _at(cx: float, cy: float, t: float, verification: float = 0.95, score: float = 0.9) -> TrackResult:
    return TrackResult(BoxXYWH(cx - 6.0, cy - 5.0, 12.0, 10.0), score, 1, timestamp_s=t, verification=verification)


def _follow(unit: ReacquireUnit, frames: int = 30, vx_px_s: float = 6.0) -> float:
    """Follow a target moving at vx from (66, 45) at 30 fps, every result trusted; returns the next frame's time."""
    for i in range(frames):
        t = i / 30.0
        res = _at(66.0 + vx_px_s * t, 45.0, t)
        assert unit.trusts(res), i
        unit.note(res, S.FOLLOWING, t)
    return frames / 30.0


def test_normal_motion_with_jitter_is_no_hop(tmp_path) -> None:
    import random
    unit, _, _ = _unit(tmp_path, "auto")
    rng = random.Random(1)
    for i in range(300):  # 10 s at 30 fps, jitter 0.1 target sizes, a speed change halfway
        t = i / 30.0
        vx = 6.0 if t < 5.0 else -9.0
        cx = 66.0 + vx * t if t < 5.0 else 66.0 + 30.0 - 9.0 * (t - 5.0)
        res = _at(cx + rng.uniform(-1.2, 1.2), 45.0 + rng.uniform(-1.2, 1.2), t, rng.uniform(0.85, 0.97))
        assert unit.trusts(res), t
        unit.note(res, S.FOLLOWING, t)
    assert unit.hop is None and unit.summary()["hops"] == 0


def test_a_hop_onto_a_look_alike_is_not_trusted_from_its_first_frame(tmp_path) -> None:
    unit, _, flog = _unit(tmp_path, "auto")
    t = _follow(unit)
    cx = 66.0 + 6.0 * t
    # the target is hidden; the tracker hops 6 px (half its size) onto a twin that checks as well as the target
    verdicts = [unit.trusts(_at(cx, 51.0 + 0.1 * i, t + i / 30.0)) for i in range(10)]
    assert verdicts == [False] * 10
    assert unit.hop is not None and unit.hop.decoy is not None
    assert unit.avoid(t + 0.3) == (unit.hop.decoy,)
    events = [e for e in _events(flog) if e["event"] == "tracker_hop"]
    assert len(events) == 1 and events[0]["look_alike"] and unit.summary()["hops"] == 1


def test_the_search_never_proposes_the_look_alike_the_tracker_hopped_onto(tmp_path) -> None:
    unit, tracker, _ = _unit(tmp_path, "auto")
    t = _follow(unit)
    twin = BoxXYWH(100.0, 40.0, 12.0, 10.0)  # where FakeSearchTracker finds its object
    track = [(t + i / 30.0, BoxXYWH(100.0 - 0.2 * (10 - i), 40.0, 12.0, 10.0)) for i in range(10)]
    tracker.visible = True  # the search sees the twin, as good a match as the target
    unit.trusts(TrackResult(track[0][1], 0.9, 1, timestamp_s=track[0][0], verification=0.95))  # the hop
    _lose(unit)
    for i, (ts, box) in enumerate(track[1:] + [(t + (10 + k) / 30.0, twin) for k in range(60)]):
        assert not unit.trusts(TrackResult(box, 0.9, 1, timestamp_s=ts, verification=0.95))
        assert not unit.step(FRAME, ts)
    assert tracker.resumed == [] and unit.summary()["proposals"] == 0


def test_a_one_frame_hop_back_on_the_track_is_a_false_alarm(tmp_path) -> None:
    unit, _, _ = _unit(tmp_path, "auto")
    t = _follow(unit)
    assert not unit.trusts(_at(66.0 + 6.0 * t, 53.0, t))  # one glitch, 0.8 sizes off
    assert unit.hop is not None
    back = [unit.trusts(_at(66.0 + 6.0 * (t + i / 30.0), 45.0, t + i / 30.0)) for i in range(1, 5)]
    assert back == [False, True, True, True] and unit.hop is None


def test_a_one_frame_collapse_of_the_template_check_is_not_trusted(tmp_path) -> None:
    unit, _, _ = _unit(tmp_path, "auto")
    t = _follow(unit, vx_px_s=0.0)
    assert not unit.trusts(_at(66.0, 45.0, t, verification=0.55))  # 0.4 below the follow's 0.95
    assert unit.trusts(_at(66.0, 45.0, t + 1 / 30.0)) and unit.hop is None


def test_a_jump_while_lost_waits_for_a_proposal(tmp_path) -> None:
    unit, tracker, _ = _unit(tmp_path, "auto")
    t = _follow(unit, vx_px_s=0.0)
    _lose(unit)
    for i in range(5):  # the box stays put on the occluder, the check low
        assert not unit.trusts(_at(66.0, 45.0, t + i / 30.0, verification=0.3))
    t += 5 / 30.0
    # the tracker jumps onto something that checks well: not trusted on its own while lost
    assert not any(unit.trusts(_at(90.0, 45.0, t + i / 30.0)) for i in range(10))
    assert unit.hop is not None and unit.hop.decoy is None and unit.avoid(t) == ()
    tracker.visible = True
    assert _run(unit, 3, t0=t + 0.5)[-1]  # the search proposes the target: its results are trusted again
    assert unit.trusts(_at(106.0, 45.0, t + 0.7)) and unit.hop is None


def test_a_false_hop_recovers_after_the_loss_was_declared(tmp_path) -> None:
    unit, _, _ = _unit(tmp_path, "auto")
    t = _follow(unit)
    assert not unit.trusts(_at(66.0 + 6.0 * t, 53.0, t))  # the glitch: the controller declares LOST at once
    _lose(unit)
    back = [unit.trusts(_at(66.0 + 6.0 * (t + i / 30.0), 45.0, t + i / 30.0)) for i in range(1, 5)]
    assert back == [False, True, True, True] and unit.hop is None and unit.avoid(t + 0.2) == ()


def _unit_lost_at_target(tmp_path) -> tuple[ReacquireUnit, FakeSearchTracker, FlightLog]:
    tracker = FakeSearchTracker()
    flog = FlightLog(tmp_path / "log.jsonl")
    unit = ReacquireUnit(tracker, "confirm", ReacquireConfig(confirm_frames=3), flog, lambda: 0.0, 0.5)
    unit.note(TrackResult(TARGET, 0.9, 1, verification=0.95), S.FOLLOWING, 0.0)
    return unit, tracker, flog


def test_confirm_takes_a_momentary_loss_found_where_the_target_was_without_asking(tmp_path) -> None:
    unit, tracker, flog = _unit_lost_at_target(tmp_path)
    _lose(unit)
    tracker.visible = True
    assert _run(unit, 3, t0=0.5) == [False, False, True] and tracker.resumed == [TARGET]
    decision = _events(flog)[-1]
    assert decision["decision"] == "accepted" and decision["by"] == "grace"


@pytest.mark.parametrize("case", ["late", "far", "hold"])
def test_confirm_asks_for_a_late_or_distant_candidate_and_after_the_hold(tmp_path, case: str) -> None:
    unit, tracker, _ = (_unit(tmp_path, "confirm") if case == "far" else _unit_lost_at_target(tmp_path))
    _lose(unit, hold=case == "hold")
    tracker.visible = True
    # late: past GRACE_S after the last good box (capture 0.0); far: 40 px (3 sizes) off, within the reach by 1.2 s
    t0 = {"late": 2.0, "far": 1.2, "hold": 0.5}[case]
    assert not any(_run(unit, 6, t0=t0)) and tracker.resumed == [] and unit.pending is not None


def test_a_jump_right_after_a_taken_proposal_is_a_hop_and_the_search_goes_on(tmp_path) -> None:
    unit, tracker, flog = _unit(tmp_path, "auto")
    _lose(unit)
    tracker.visible = True
    assert _run(unit, 3)[-1]  # taken at TARGET, t = 2.07
    cx, cy = TARGET.center
    for i in range(3):  # the resumed tracker stays on the re-acquired target: trusted
        assert unit.trusts(_at(cx, cy, 2.1 + i / 30.0))
    # the target hides again and the tracker jumps a target size onto a look-alike beside it
    assert not unit.trusts(_at(cx + 12.0, cy, 2.2))
    assert unit.hop is not None and unit.hop.decoy is not None
    assert any(e["event"] == "tracker_hop" for e in _events(flog))
    tracker.visible = False
    _run(unit, 2, t0=2.3)
    assert unit.searching  # searched afresh, the look-alike avoided


def test_the_resumed_tracker_sliding_onto_a_look_alike_is_caught_and_avoided(tmp_path) -> None:
    # a CI run under load: the proposal was taken 0.1 s before the target hid again, and the resumed tracker slid
    # (no jump) onto a same-kind car beside it, whose template check is under the proposal's floor
    unit, tracker, flog = _unit(tmp_path, "auto")
    _lose(unit)
    tracker.visible = True
    assert _run(unit, 3)[-1]  # taken at TARGET
    cx, cy = TARGET.center
    assert unit.trusts(_at(cx, cy, 2.1))
    verdicts = [unit.trusts(_at(cx + 0.5 * i, cy, 2.13 + i / 30.0, verification=0.75)) for i in range(1, 6)]
    assert not any(verdicts)  # under the floor 0.83: none reaches the controller
    assert unit.counts["slides"] == 1 and unit.hop is not None and unit.hop.decoy is not None
    assert any(e["event"] == "tracker_slide" for e in _events(flog))
    tracker.visible = False
    _run(unit, 2, t0=2.4)
    assert unit.searching  # searched afresh, the look-alike avoided
    assert unit.avoid(2.45)


def test_following_again_after_a_take_keeps_the_track_and_the_probation(tmp_path) -> None:
    unit, tracker, _ = _unit(tmp_path, "auto")
    _lose(unit)
    tracker.visible = True
    assert _run(unit, 3)[-1]  # taken at TARGET, capture 2.07
    cx, cy = TARGET.center
    for i in range(3):
        assert unit.trusts(_at(cx, cy, 2.1 + i / 30.0))
    unit.on_transition(Transition(2.2, S.LOST, S.FOLLOWING, "re-acquired: 3 consecutive frames"))
    assert not unit.trusts(_at(cx + 12.0, cy, 2.2))  # a jump right after the return to FOLLOWING: a hop at once
    assert unit.hop is not None


def test_within_the_probation_a_result_under_the_proposals_floor_does_not_reach_the_controller(tmp_path) -> None:
    unit, tracker, _ = _unit(tmp_path, "auto")
    _lose(unit)
    tracker.visible = True
    assert _run(unit, 3)[-1]
    cx, cy = TARGET.center
    for i in range(3):
        assert unit.trusts(_at(cx, cy, 2.1 + i / 30.0))
    unit.on_transition(Transition(2.2, S.LOST, S.FOLLOWING, "re-acquired"))
    assert not unit.trusts(_at(cx, cy, 2.23, verification=0.78))  # under 0.83, within 2 s of the take
    assert unit.trusts(_at(cx, cy, 2.27, verification=0.9))


class _GatedSearchTracker(FakeSearchTracker):
    """Each search crop waits for `gate` (a crop still running beside the loop) and notes its thread; resume
    notes the frame it was given."""

    def __init__(self) -> None:
        super().__init__()
        self.gate = threading.Event()
        self.threads: list[str] = []
        self.resumed_frames: list[np.ndarray] = []
        self.fail = False

    def search(self, *args, **kwargs):
        self.threads.append(threading.current_thread().name)
        assert self.gate.wait(5.0), "the test never released the crop"
        if self.fail:
            raise RuntimeError("crop failed")
        return super().search(*args, **kwargs)

    def resume(self, frame_bgr, box_xywh) -> None:
        super().resume(frame_bgr, box_xywh)
        self.resumed_frames.append(frame_bgr)


def _beside(tmp_path) -> tuple[ReacquireUnit, _GatedSearchTracker]:
    tracker = _GatedSearchTracker()
    unit = ReacquireUnit(tracker, "auto", ReacquireConfig(confirm_frames=3), FlightLog(tmp_path / "log.jsonl"),
                         lambda: 0.0, 0.5, beside=True)
    unit.note(TrackResult(BoxXYWH(60.0, 40.0, 12.0, 10.0), 0.9, 1, verification=0.95), S.FOLLOWING, 0.0)
    _lose(unit)
    return unit, tracker


def _frames(n: int) -> list[np.ndarray]:
    return [np.full((90, 160, 3), i, np.uint8) for i in range(n)]


def test_beside_the_loop_a_search_step_runs_on_its_own_thread_and_never_holds_a_frame(tmp_path) -> None:
    unit, tracker = _beside(tmp_path)
    tracker.visible = True
    frames = _frames(12)
    try:
        assert not unit.step(frames[0], 2.0)  # handed over: returns while the crop is still blocked
        assert not unit.step(frames[1], 2.03)  # the crop still runs: this frame gets no step of its own
        assert unit.counts["busy_frames"] == 1 and unit.counts["search_frames"] == 1
        tracker.gate.set()
        taken, i = False, 2
        while not taken and i < len(frames):
            deadline = time.monotonic() + 5.0
            while unit._job is not None and not unit._job.future.done() and time.monotonic() < deadline:
                time.sleep(0.001)
            taken = unit.step(frames[i], 2.0 + i / 30.0)
            i += 1
        assert taken  # held for three steps: taken
        assert all(name.startswith("reacquire-search") for name in tracker.threads)
        assert threading.current_thread().name not in tracker.threads
        # taken on the frame its last step searched, not on the newer frame it was collected with
        assert tracker.resumed_frames[-1] is frames[i - 2]
        assert unit.counts["accepted"] == 1
    finally:
        tracker.gate.set()
        unit.close()
    assert unit._executor is None  # the worker thread ended with the run


def test_a_search_step_still_running_when_the_search_ends_is_dropped(tmp_path) -> None:
    unit, tracker = _beside(tmp_path)
    tracker.visible = True
    try:
        for i in range(3):  # three steps held: the third's result would be taken
            assert not unit.step(FRAME, 2.0 + i / 30.0)
            tracker.gate.set()
            unit._job.future.result(timeout=5.0)
            tracker.gate.clear()
        tracker.gate.clear()
        unit.step(FRAME, 2.1)  # collects the third (taken) ...
        assert unit.counts["accepted"] == 1
        unit.on_transition(Transition(3.0, S.LOST, S.FOLLOWING, "re-acquired"))
        # a new loss: the search starts afresh; a step runs, then an operator stop ends it mid-step
        unit.on_transition(Transition(4.0, S.FOLLOWING, S.LOST, "COASTING: target not seen"))
        assert not unit.step(FRAME, 4.1)
        assert unit._job is not None and not unit._job.future.done()
        unit.cancel()
        tracker.gate.set()
        unit.settle()  # what a new selection does before touching the tracker: waits, drops the result
        assert unit._job is None
        for i in range(5):
            assert not unit.step(FRAME, 4.2 + i / 30.0)  # disarmed: nothing is proposed or taken
        assert unit.counts["accepted"] == 1 and unit.counts["proposals"] == 1
    finally:
        tracker.gate.set()
        unit.close()


def test_a_search_step_that_fails_beside_the_loop_fails_the_run_on_the_tracking_thread(tmp_path) -> None:
    unit, tracker = _beside(tmp_path)
    tracker.visible, tracker.fail = True, True
    try:
        unit.step(FRAME, 2.0)
        tracker.gate.set()
        with pytest.raises(RuntimeError, match="crop failed"):
            unit._job.future.result(timeout=5.0)
        with pytest.raises(RuntimeError, match="crop failed"):
            unit.step(FRAME, 2.03)
    finally:
        tracker.gate.set()
        unit.close()


def test_a_search_ended_while_its_step_runs_is_stopped_after_the_step_and_its_failure_is_moot(tmp_path) -> None:
    # an operator stop (another thread) ends the search while its step runs beside the loop; a new loss re-arms
    # before the tracking thread collects the step, which failed (as the real search's does when stopped under
    # it). Seen once in a loaded soak: the dropped step's error ended the run.
    unit, tracker = _beside(tmp_path)
    tracker.visible = True
    inside = threading.Event()
    stops_during_a_step: list[bool] = []
    crop = tracker.search

    def search(*args, **kwargs):
        inside.set()
        try:
            return crop(*args, **kwargs)
        finally:
            inside.clear()

    tracker.search = search  # type: ignore[method-assign]
    stop = unit.search.stop

    def noted_stop() -> None:
        stops_during_a_step.append(inside.is_set())
        stop()

    unit.search.stop = noted_stop  # type: ignore[method-assign]
    try:
        assert not unit.step(FRAME, 2.0)
        assert inside.wait(5.0)
        unit.cancel()
        unit.on_transition(Transition(2.05, S.FOLLOWING, S.LOST, "COASTING: target not seen"))
        tracker.fail = True
        tracker.gate.set()
        with pytest.raises(RuntimeError, match="crop failed"):
            unit._job.future.result(timeout=5.0)
        tracker.fail = False
        assert not unit.step(FRAME, 2.1)  # collected: dropped, its search stopped now, a new one started
        assert stops_during_a_step == [False]
        assert unit.counts["searches"] == 2 and unit.counts["search_frames"] == 2
        unit._job.future.result(timeout=5.0)
        unit.step(FRAME, 2.13)  # the new search's step is collected as usual
        assert unit.searching
    finally:
        tracker.gate.set()
        unit.close()


def test_offline_each_frame_waits_for_its_own_search_step(tmp_path) -> None:
    """beside=False (source.pace asap): the step runs on the calling thread, so a replay's decisions repeat."""
    unit, tracker, _ = _unit(tmp_path, "auto")
    _lose(unit)
    tracker.visible = True
    assert _run(unit, 3) == [False, False, True]
    assert unit._executor is None
