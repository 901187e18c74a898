"""Re-acquisition: the consecutive-frame rule, the widening schedule, the time budget, config errors, distractors;
and SGDViTTracker.search / resume with the default weights."""

from __future__ import annotations

import numpy as np
import pytest

from tracker.config import TrackerConfigError
from tracker.inference import SearchHit
from tracker.reacquire import (
    Proposal,
    ReacquireConfig,
    Reacquirer,
    rings_to_cover,
    sweep_rings,
    tile_centres,
)
from tracker.types import BoxXYWH, TrackerError

W, H = 640, 360
FRAME = np.zeros((H, W, 3), np.uint8)
CROP_PX = 100.0  # the fake's search crop; a crop sees objects within +-28 px of its centre (the score map's span)


class FakeSearch:
    """A tracker whose search() sees the objects set for the current frame when they fall inside the crop."""

    def __init__(self, clock: list[float] | None = None, crop_ms: float = 10.0) -> None:
        self.objects: list[tuple] = []  # box, score, verification[, core verification]
        self.calls: list[tuple[float, float]] = []
        self.resumed: BoxXYWH | None = None
        self.clock, self.crop_ms = clock, crop_ms

    def search_crop_px(self, target_wh, crop_scale=1.0) -> float:
        return CROP_PX * crop_scale

    def search(self, frame_bgr, center_xy, target_wh, crop_scale=1.0, top_k=3) -> list[SearchHit]:
        self.calls.append(center_xy)
        if self.clock is not None:
            self.clock[0] += self.crop_ms / 1000.0
        reach = 0.28 * CROP_PX * crop_scale
        return [SearchHit(*o) for o in self.objects
                if abs(o[0].center[0] - center_xy[0]) <= reach and abs(o[0].center[1] - center_xy[1]) <= reach]

    def resume(self, frame_bgr, box_xywh) -> None:
        self.resumed = box_xywh


def _box(cx: float, cy: float, w: float = 30.0, h: float = 20.0) -> BoxXYWH:
    return BoxXYWH(cx - w / 2, cy - h / 2, w, h)


def _run(reacq: Reacquirer, frames: int) -> list[Proposal | None]:
    return [reacq.step(FRAME) for _ in range(frames)]


def test_proposes_only_after_confirm_frames_in_a_row():
    fake = FakeSearch()
    reacq = Reacquirer(fake, ReacquireConfig(confirm_frames=3))
    reacq.start(_box(320, 180), (W, H), reference_verification=0.8)
    fake.objects = [(_box(330, 185), 0.9, 0.8)]  # next to the last position: found by the first crop
    out = _run(reacq, 3)
    assert out[0] is None and out[1] is None
    assert out[2] is not None and out[2].frames_held == 3
    assert out[2].box == _box(330, 185) and out[2].verification == pytest.approx(0.8)
    again = reacq.step(FRAME)  # still held: the proposal follows it (for a confirm prompt)
    assert again is not None and again.frames_held == 4


def test_a_missed_frame_restarts_the_count():
    fake = FakeSearch()
    reacq = Reacquirer(fake, ReacquireConfig(confirm_frames=3))
    reacq.start(_box(320, 180), (W, H), reference_verification=0.8)
    target = (_box(330, 185), 0.9, 0.8)
    out = []
    for visible in [True, True, False] + [True] * 60:
        fake.objects = [target] if visible else []
        out.append(reacq.step(FRAME))
    first = next(i for i, p in enumerate(out) if p is not None)
    assert first >= 5 and out[first].frames_held == 3  # held 2, missed, then 3 in a row from the new find


def test_a_jump_is_not_a_consistent_position():
    fake = FakeSearch()
    reacq = Reacquirer(fake, ReacquireConfig(confirm_frames=3, max_step_frac=0.5))
    reacq.start(_box(320, 180), (W, H), reference_verification=0.8)
    for cx in (330, 330, 352):  # the last move (22 px) is more than half the box (15 px): a new candidate
        fake.objects = [(_box(cx, 185), 0.9, 0.8)]
        last = reacq.step(FRAME)
    assert last is None


def test_low_score_or_verification_is_no_candidate():
    fake = FakeSearch()
    reacq = Reacquirer(fake, ReacquireConfig(confirm_frames=1, score_min=0.6, verify_min=0.6))
    reacq.start(_box(320, 180), (W, H))
    fake.objects = [(_box(320, 180), 0.5, 0.9), (_box(330, 180), 0.9, 0.55)]
    assert _run(reacq, 5) == [None] * 5


def test_widening_schedule_starts_at_the_last_position_and_covers_the_frame():
    assert [r for r, _ in zip(sweep_rings(5), range(7))] == [0, 1, 2, 4, 5, 0, 1]
    centre = (600.0, 40.0)
    step = 50.0
    full = rings_to_cover(centre, (W, H), step)
    tiles = tile_centres(centre, (W, H), step, full)
    assert tiles[0] == centre
    mid = tile_centres((320.0, 180.0), (W, H), step, 3)
    rings = [max(abs(x - 320.0), abs(y - 180.0)) / step for x, y in mid]
    assert rings == sorted(rings) and rings[:9] == [0] + [1] * 8  # nearest ring first
    assert all(0 <= x <= W and 0 <= y <= H for x, y in tiles)
    grid = np.stack(np.meshgrid(np.arange(0, W + 1, 10), np.arange(0, H + 1, 10)), -1).reshape(-1, 2)
    t = np.array(tiles)
    nearest = np.abs(grid[:, None, :] - t[None]).max(axis=2).min(axis=1)
    assert nearest.max() <= step / 2 + 1e-6  # every point of the frame within half a step of a tile


def test_reacquirer_widens_then_searches_the_whole_frame():
    fake = FakeSearch()
    reacq = Reacquirer(fake, ReacquireConfig(crops_per_frame=3, tile_step_frac=0.5))
    reacq.start(_box(100, 100), (W, H))
    _run(reacq, 60)
    first = fake.calls[:10]
    assert first[0] == (100.0, 100.0)
    reach = [max(abs(x - 100), abs(y - 100)) for x, y in first]
    assert reach[0] == 0 and max(reach[1:9]) <= 50  # ring 1 after ring 0
    # a target far from the last position is found once the sweeps reach it
    fake.calls.clear()
    fake.objects = [(_box(600, 330), 0.9, 0.8)]
    out = _run(reacq, 140)  # one crop of three watches the last position meanwhile
    assert any(p is not None for p in out)


def test_the_predicted_neighbourhood_is_watched_while_the_sweep_is_far_out():
    fake = FakeSearch()
    reacq = Reacquirer(fake, ReacquireConfig(confirm_frames=3, crops_per_frame=3))
    reacq.start(_box(100, 100), (W, H), reference_verification=0.8)
    _run(reacq, 12)
    assert reacq.last_stats.ring_max not in (0, 1)  # the sweep is out past the first ring
    fake.objects = [(_box(140, 110), 0.9, 0.8)]  # back beside where it was lost
    out = _run(reacq, 12)  # 9 tiles watched one a frame, then 3 frames held
    assert any(p is not None for p in out)


def test_time_budget_limits_crops_per_frame():
    clock = [0.0]
    fake = FakeSearch(clock, crop_ms=10.0)
    reacq = Reacquirer(fake, ReacquireConfig(crops_per_frame=8, budget_ms=25.0), clock=lambda: clock[0])
    reacq.start(_box(320, 180), (W, H))
    reacq.step(FRAME)
    assert reacq.last_stats.crops == 2  # 10 ms each: a third would end at 30 ms > 25 ms
    assert reacq.crop_ms == pytest.approx(10.0)
    reacq = Reacquirer(fake, ReacquireConfig(crops_per_frame=8, budget_ms=5.0), clock=lambda: clock[0])
    reacq.start(_box(320, 180), (W, H))
    reacq.step(FRAME)
    assert reacq.last_stats.crops == 1  # the first crop always runs
    reacq = Reacquirer(fake, ReacquireConfig(crops_per_frame=3), clock=lambda: clock[0])
    reacq.start(_box(320, 180), (W, H))
    reacq.step(FRAME)
    assert reacq.last_stats.crops == 3  # no budget: the crop count alone


def test_distractor_with_lower_verification_is_not_proposed():
    fake = FakeSearch()
    reacq = Reacquirer(fake, ReacquireConfig(confirm_frames=3, verify_min=0.6, verify_margin=0.15))
    reacq.start(_box(320, 180), (W, H), reference_verification=0.85)  # proposals need a mean of 0.7 or more
    distractor = (_box(150, 80), 0.95, 0.65)
    fake.objects = [distractor]
    assert all(p is None for p in _run(reacq, 90))
    fake.objects = [distractor, (_box(335, 190), 0.9, 0.8)]  # the target is back near where it was lost
    out = [p for p in _run(reacq, 30) if p is not None]
    assert out and all(p.box == _box(335, 190) for p in out)


def test_a_held_candidate_that_cannot_be_proposed_does_not_take_every_crop():
    # closed-loop bench seeds 10 and 12: with room for one crop a frame, a look-alike under the threshold was
    # followed with that crop for 9 s while the target came back 100 px away and was never searched
    clock = [0.0]
    fake = FakeSearch(clock, crop_ms=10.0)
    reacq = Reacquirer(fake, ReacquireConfig(confirm_frames=3, verify_min=0.6, verify_margin=0.1, budget_ms=5.0),
                       clock=lambda: clock[0])
    reacq.start(_box(320, 180), (W, H), reference_verification=0.9)  # proposals need 0.8 or more
    look_alike = (_box(330, 185), 0.95, 0.7)
    fake.objects = [look_alike]
    assert all(p is None for p in _run(reacq, 10))
    assert all(n == 1 for n in [reacq.last_stats.crops])  # one crop a frame
    fake.objects = [look_alike, (_box(420, 220), 0.9, 0.95)]  # the target, elsewhere
    out = [p for p in _run(reacq, 150) if p is not None]
    assert out and out[0].box == _box(420, 220)


def test_context_match_with_a_low_core_check_is_not_proposed():
    fake = FakeSearch()
    reacq = Reacquirer(fake, ReacquireConfig(confirm_frames=3, core_min=0.7))
    reacq.start(_box(320, 180), (W, H), reference_verification=0.75)
    fake.objects = [(_box(330, 180), 0.9, 0.72, 0.6)]  # the background the target stood on: context matches
    assert all(p is None for p in _run(reacq, 10))
    fake.objects = [(_box(330, 180), 0.9, 0.72, 0.8)]
    assert _run(reacq, 3)[-1] is not None


def test_of_two_candidates_a_far_one_needs_more_and_near_equal_ones_are_ambiguous():
    fake = FakeSearch()
    reacq = Reacquirer(fake, ReacquireConfig(confirm_frames=1, crops_per_frame=64, rival_margin=0.1,
                                             ambiguity_margin=0.05))
    reacq.start(_box(320, 180), (W, H), reference_verification=0.8)
    near, far = (_box(345, 180), 0.9, 0.76), (_box(260, 140), 0.9, 0.78)
    assert reacq.verify_threshold(_box(40, 30)) > reacq.verify_threshold(near[0])
    fake.objects = [near, far]
    out = _run(reacq, 10)  # both seen in the first sweeps: which one is the target is not known
    assert all(p is None for p in out) and reacq.last_stats.ambiguous
    fake.objects = [near, (far[0], 0.9, 0.68)]  # the other one clearly worse: the near one is proposed
    out = _run(reacq, 20)
    assert any(p is not None and p.box == near[0] for p in out)
    assert all(p is None or p.box == near[0] for p in out)


def test_a_candidate_out_of_the_targets_reach_is_no_candidate_until_the_reach_grows():
    fake = FakeSearch()
    cfg = ReacquireConfig(confirm_frames=3, crops_per_frame=64, reach_base_sizes=2.0, reach_speed_sizes_s=1.5)
    reacq = Reacquirer(fake, cfg)
    reacq.start(_box(320, 180), (W, H), reference_verification=0.8, timestamp_s=0.0)
    far = _box(470, 180)  # 150 px = 5 sizes (30 px) away: in reach after 2 s
    fake.objects = [(far, 0.9, 0.8)]
    early = [reacq.step(FRAME, 0.1 + i / 30.0) for i in range(30)]
    assert all(p is None for p in early)
    assert not reacq.within_reach(far, 1.0) and reacq.within_reach(far, 2.1)
    late = [reacq.step(FRAME, 2.1 + i / 30.0) for i in range(30)]
    assert any(p is not None and p.box == far for p in late)
    assert reacq.reach_at(None) == float("inf")


def test_a_given_prediction_moves_the_reach_and_the_far_extra_and_stays_on_the_frame():
    fake = FakeSearch()
    cfg = ReacquireConfig(confirm_frames=3, reach_base_sizes=2.0, reach_speed_sizes_s=1.5)
    reacq = Reacquirer(fake, cfg)
    # the application's prediction (the camera's own turn): the target crosses to the right at 150 px/s
    reacq.start(_box(320, 180), (W, H), reference_verification=0.8, timestamp_s=0.0,
                predict=lambda t: (320.0 + 150.0 * t, 180.0))
    assert reacq.predicted_center(1.0) == (470.0, 180.0)
    assert reacq.within_reach(_box(470, 180), 1.0) and not reacq.within_reach(_box(320, 180), 1.0)
    reacq.step(FRAME, 1.0)
    assert reacq.verify_threshold(_box(470, 180)) < reacq.verify_threshold(_box(320, 180))
    assert reacq.predicted_center(10.0) == (float(W), 180.0)  # onto the frame
    nan = Reacquirer(fake, cfg)
    nan.start(_box(320, 180), (W, H), timestamp_s=0.0, predict=lambda t: (float("nan"), 180.0))
    assert nan.predicted_center(1.0) == (320.0, 180.0)  # an unknown prediction: the last centre


def test_a_known_other_object_is_never_proposed_nor_a_rival():
    fake = FakeSearch()
    reacq = Reacquirer(fake, ReacquireConfig(confirm_frames=3, crops_per_frame=64))
    reacq.start(_box(320, 180), (W, H), reference_verification=0.8)
    twin = _box(330, 200)  # matches as well as the target does
    fake.objects = [(twin, 0.95, 0.82)]
    assert all(reacq.step(FRAME, avoid=[twin]) is None for _ in range(30))
    target = _box(420, 150)
    fake.objects = [(twin, 0.95, 0.82), (target, 0.9, 0.8)]
    out = [reacq.step(FRAME, avoid=[twin]) for _ in range(20)]
    assert any(p is not None for p in out) and all(p is None or p.box == target for p in out)
    fake.objects = [(twin, 0.95, 0.82), (target, 0.9, 0.8)]  # not known as another: the two are ambiguous
    reacq.start(_box(320, 180), (W, H), reference_verification=0.8)
    assert all(p is None for p in _run(reacq, 20))


def test_accept_resumes_the_tracker_and_ends_the_search():
    fake = FakeSearch()
    reacq = Reacquirer(fake, ReacquireConfig(confirm_frames=1))
    reacq.start(_box(320, 180), (W, H))
    fake.objects = [(_box(325, 180), 0.9, 0.8)]
    p = reacq.step(FRAME)
    assert p is not None
    reacq.accept(FRAME, p)
    assert fake.resumed == p.box and not reacq.active
    with pytest.raises(TrackerError, match="before start"):
        reacq.step(FRAME)


@pytest.mark.parametrize("kw,match", [
    ({"crops_per_frame": 0}, r"reacquire.crops_per_frame=0 is out of range; allowed \[1, 64\]"),
    ({"crops_per_frame": 2.5}, r"reacquire.crops_per_frame=2.5 must be an integer"),
    ({"confirm_frames": True}, r"reacquire.confirm_frames=True must be an integer"),
    ({"verify_min": 1.5}, r"reacquire.verify_min=1.5 is out of range; allowed \[-1.0, 1.0\]"),
    ({"budget_ms": float("nan")}, r"reacquire.budget_ms=nan must be a number"),
    ({"scales": (1.0, 9.0)}, r"reacquire.scales=\(1.0, 9.0\) must be 1 to 4 numbers"),
    ({"scales": ()}, r"reacquire.scales"),
])
def test_config_errors_name_key_value_and_range(kw, match):
    with pytest.raises(TrackerConfigError, match=match):
        ReacquireConfig(**kw)


def test_config_from_dict_rejects_unknown_keys_and_takes_lists():
    assert ReacquireConfig.from_dict({"scales": [1.0, 1.5]}).scales == (1.0, 1.5)
    with pytest.raises(TrackerConfigError, match=r"unknown reacquire keys \['crops'\]"):
        ReacquireConfig.from_dict({"crops": 3})


def test_start_checks_its_inputs():
    reacq = Reacquirer(FakeSearch())
    with pytest.raises(TrackerError, match="last_box"):
        reacq.start((10, 10, 0, 5), (W, H))
    with pytest.raises(TrackerError, match="frame_size"):
        reacq.start((10, 10, 5, 5), (4, 4))


# -- with the default weights -------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def sgdvit_episode():
    from tracker.inference import SGDViTTracker
    from tracker.loss_episodes import LossEpisode

    return SGDViTTracker(), LossEpisode(3, "distractor", pre_s=0.5, post_s=2.0, lost_s=3.0)


def test_search_finds_the_target_and_leaves_tracking_state_alone(sgdvit_episode):
    tracker, ep = sgdvit_episode
    first = ep.frame(0)
    tracker.initialize(first.image, first.target_box)
    after = ep.frame(ep.loss_end + 30)
    centre, size = tracker._center.copy(), tracker._size.copy()
    tx, ty = after.target_box.center
    hits = tracker.search(after.image, (tx + 25, ty - 15), (first.target_box.w, first.target_box.h))
    assert np.array_equal(tracker._center, centre) and np.array_equal(tracker._size, size)
    best = hits[0]
    assert abs(best.box.center[0] - tx) < after.target_box.w / 2 and abs(best.box.center[1] - ty) < after.target_box.h / 2
    assert best.score > 0.6 and best.verification > 0.5
    dx, dy = after.distractor_box.center
    d_hits = tracker.search(after.image, (dx, dy), (first.target_box.w, first.target_box.h))
    assert max(h.verification for h in d_hits) < best.verification


def test_resume_keeps_the_original_template(sgdvit_episode):
    tracker, ep = sgdvit_episode
    first = ep.frame(0)
    tracker.initialize(first.image, first.target_box)
    zf, template = tracker._zf, tracker._template_vec.copy()
    back = ep.frame(ep.loss_end + 5)
    tracker.resume(back.image, back.target_box)
    assert tracker._zf is zf and np.array_equal(tracker._template_vec, template)
    assert tracker._center == pytest.approx(back.target_box.center)
    r = tracker.track(ep.frame(ep.loss_end + 6).image)
    truth = ep.frame(ep.loss_end + 6).target_box
    assert abs(r.box.center[0] - truth.center[0]) < truth.w / 2


# -- the synthetic loss episodes ----------------------------------------------------------------------------


@pytest.mark.parametrize("scenario,lo,hi", [("occluder", 2.8, 5.6), ("leave_frame", 2.0, 4.1)])
def test_loss_episode_hides_the_target_for_the_planned_time(scenario, lo, hi):
    from tracker.loss_episodes import VISIBLE_FRAC, LossEpisode

    ep = LossEpisode(11, scenario)
    assert lo <= (ep.loss_end - ep.loss_start) / ep.fps <= hi
    assert ep.loss_start >= 0.8 * ep.fps  # seen for about a second first
    assert ep.frame(0).target_visible_frac >= VISIBLE_FRAC
    hidden = ep.frame((ep.loss_start + ep.loss_end) // 2)
    assert hidden.target_visible_frac < VISIBLE_FRAC
    assert ep.frame(ep.loss_end).target_visible_frac >= VISIBLE_FRAC
    again = LossEpisode(11, scenario).frame(ep.loss_end)
    assert np.array_equal(again.image, ep.frame(ep.loss_end).image)


def test_distractor_episode_keeps_a_same_kind_object_in_view():
    from tracker.loss_episodes import LossEpisode

    ep = LossEpisode(11, "distractor")
    assert ep.distractor_path is not None and ep.distractor_color != ep.color
    mid = ep.frame((ep.loss_start + ep.loss_end) // 2)
    assert mid.distractor_box is not None
    with pytest.raises(TrackerError, match="scenario must be one of"):
        LossEpisode(1, "fog")
