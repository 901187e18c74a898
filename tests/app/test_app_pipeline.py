"""The pipeline with a fake link and a list source: operator seam, state machine wiring, safe stop on errors."""
from __future__ import annotations

import math
import threading
import time
from pathlib import Path

import numpy as np
import pytest

from app.config import validate_dict
from app.ingest import Frame, FrameMailbox
from app.operator import OperatorControl, OperatorStatus
from app.pipeline import Pipeline
from app.recording import read_log
from flight.control.history import StateHistory
from flight.control.types import VehicleState, VelocityBodyCmd
from flight.link.sender import LinkEvents
from tracker.types import BoxXYWH, TrackResult

W, H = 160, 120


class FakeLink:
    """The FlightLink surface the pipeline uses, recording calls; setpoints are 'sent' at once."""

    backend_name = "fake"
    autopilot = "px4"

    def __init__(self) -> None:
        self.events = LinkEvents()
        self.history = StateHistory()
        self.calls: list[str] = []
        self.sent: list[VelocityBodyCmd] = []
        self._times: list[float] = []
        self.following = False
        self.refuse = False

    def state(self) -> VehicleState:
        st = VehicleState(time_s=time.monotonic(), ned_position_m=(0.0, 0.0, -10.0), yaw_deg=0.0, relative_alt_m=10.0,
                          flight_mode="OFFBOARD" if self.following else "HOLD", armed=True, in_air=True)
        self.history.append(st)
        return st

    def send(self, cmd: VelocityBodyCmd) -> None:
        self.sent.append(cmd)
        self._times.append(time.monotonic())

    def send_times(self) -> list[float]:
        return list(self._times)

    def start_follow(self) -> None:
        self.calls.append("start_follow")
        if self.refuse:
            from flight.control.types import CommandRejected

            raise CommandRejected("set OFFBOARD", "DENIED")
        self.following = True

    def stop_follow(self) -> None:
        self.calls.append("stop_follow")
        self.following = False

    def request_action(self, action: str) -> None:
        self.calls.append(action)
        self.following = False

    def stats(self) -> dict:
        return {"rate_hz": 20.0, "takeover_mode": "POSCTL"}


class ListSource:
    def __init__(self, frames: list[np.ndarray], gate: threading.Event | None = None,
                 hold: threading.Event | None = None) -> None:
        self.frames = frames
        self.mailbox = FrameMailbox(lossless=True)
        self.gate = gate  # frames from index 3 on wait for it
        self.hold = hold  # frames from index 6 on wait for it (keeps the run alive while an operator acts)
        self._thread = threading.Thread(target=self._run, daemon=True)

    def _run(self) -> None:
        for i, img in enumerate(self.frames):
            if self.gate is not None and i == 3:
                self.gate.wait(10.0)
            if self.hold is not None and i == 6:
                self.hold.wait(10.0)
            if not self.mailbox.put(Frame(img, i, time.monotonic() - 0.0, i / 30.0), timeout_s=10.0):
                break
        self.mailbox.close()

    def start(self) -> None:
        self._thread.start()

    def stop(self) -> None:
        self.mailbox.close()

    def stats(self) -> dict:
        return {"frames_read": len(self.frames), "frames_dropped": self.mailbox.dropped, "frames_corrupt": 0}


class BoxTracker:
    """Reports a fixed box right of centre (or raises on a given frame)."""

    name = "box"

    def __init__(self, fail_on: int | None = None) -> None:
        self.fail_on = fail_on
        self.n = 0

    def initialize(self, frame, box) -> None:
        self.n = 0

    def track(self, frame, timestamp_s=None) -> TrackResult:
        self.n += 1
        if self.fail_on is not None and self.n == self.fail_on:
            raise RuntimeError("tracker exploded")
        return TrackResult(BoxXYWH(110, 50, 20, 20), 0.9, self.n, timestamp_s)


def _config(**target) -> object:
    return validate_dict({
        "station": "unit",
        "camera": {"width_px": W, "height_px": H},
        "target": {"box": None, "auto_follow": False, **target},
        "control": {"schedule": "per_frame"},
        "recording": {"video": False, "plots": False},
    })


def _frames(n: int) -> list[np.ndarray]:
    rng = np.random.default_rng(0)
    return [rng.integers(0, 255, (H, W, 3), dtype=np.uint8) for _ in range(n)]


def test_pipeline_is_an_operator_control() -> None:
    assert issubclass(Pipeline, object) and isinstance(
        Pipeline(_config(), link=FakeLink(), source=ListSource([]), tracker=BoxTracker(), out_dir=Path("/tmp/x-unit")),
        OperatorControl)


def test_config_box_auto_follow_yaw_sign_and_log(tmp_path: Path) -> None:
    link = FakeLink()
    pipe = Pipeline(_config(box="100,40,40,40", auto_follow=True), link=link, source=ListSource(_frames(20)),
                    tracker=BoxTracker(), out_dir=tmp_path)
    seen: list[OperatorStatus] = []
    pipe.add_status_listener(seen.append)
    summary = pipe.run(end_action="hold")
    names = [r["to"] for r in read_log(tmp_path / "log.jsonl") if r["type"] == "state"]
    assert names == ["CONNECTED", "AWAITING_TARGET", "TRACKING", "FOLLOWING", "HOLDING"]
    assert link.calls == ["start_follow", "stop_follow"]
    assert summary["frames"] == 20
    # the box is right of centre: the commands turn clockwise, within the link's default limits
    assert link.sent and max(c.yawspeed_deg_s for c in link.sent) > 0
    assert all(c.yawspeed_deg_s >= 0 and abs(c.yawspeed_deg_s) <= 60 for c in link.sent)
    assert seen and seen[-1].state == "HOLDING"
    assert (tmp_path / "config.yaml").exists() and (tmp_path / "summary.json").exists()
    assert summary["latency_ms_median"] is not None


def _wait_for_state(pipe: Pipeline, state: str, timeout_s: float = 10.0) -> None:
    deadline = time.monotonic() + timeout_s
    while pipe.sm.state.value != state:
        if time.monotonic() > deadline:
            raise AssertionError(f"pipeline never reached {state}; it is {pipe.sm.state.value}")
        time.sleep(0.01)


def test_operator_select_follow_stop_clear_abort(tmp_path: Path) -> None:
    link = FakeLink()
    gate, hold = threading.Event(), threading.Event()
    pipe = Pipeline(_config(), link=link, source=ListSource(_frames(40), gate, hold), tracker=BoxTracker(),
                    out_dir=tmp_path)
    results: dict = {}

    def operator() -> None:
        _wait_for_state(pipe, "AWAITING_TARGET")
        for bad, why in (((0.1, 0.1, math.nan, 0.2), "finite"), ((0.1, 0.1, 0.0, 0.2), "empty"),
                         ((0.9, 0.9, 0.3, 0.3), "outside"), ((0.1, 0.1, 0.001, 0.001), "smaller")):
            with pytest.raises(ValueError, match=why):
                pipe.select_target(bad)
        with pytest.raises(ValueError, match="no target"):
            pipe.start_follow()
        pipe.select_target((0.6, 0.4, 0.15, 0.2))
        gate.set()
        _wait_for_state(pipe, "TRACKING")
        results["status_tracking"] = pipe.status()
        pipe.start_follow()
        results["after_start"] = pipe.sm.state.value
        pipe.stop_follow()
        results["after_stop"] = pipe.sm.state.value
        pipe.start_follow()
        pipe.abort()
        results["after_abort"] = pipe.sm.state.value
        pipe.clear_target()
        results["after_clear"] = pipe.sm.state.value
        results["frame"] = pipe.latest_annotated_frame()
        hold.set()

    t = threading.Thread(target=operator, daemon=True)  # never keeps pytest alive if the pipeline misbehaves
    t.start()
    pipe.run(end_action="hold")
    t.join(5)
    st = results["status_tracking"]
    assert st.state == "TRACKING" and st.box_norm is not None and st.armed and st.link_ok
    assert st.frame_width_px == W and st.frame_height_px == H
    assert results["after_start"] == "FOLLOWING" and results["after_stop"] == "HOLDING"
    assert results["after_abort"] == "HOLDING" and results["after_clear"] == "AWAITING_TARGET"
    assert results["frame"] is not None and results["frame"].shape == (H, W, 3)
    assert link.calls.count("start_follow") == 2 and "stop_follow" in link.calls


def test_exception_anywhere_ends_in_the_safe_stop(tmp_path: Path) -> None:
    link = FakeLink()
    pipe = Pipeline(_config(box="100,40,40,40", auto_follow=True), link=link, source=ListSource(_frames(20)),
                    tracker=BoxTracker(fail_on=5), out_dir=tmp_path)
    with pytest.raises(RuntimeError, match="tracker exploded"):
        pipe.run()
    assert link.calls[-1] == "stop_follow" and not link.following
    assert link.sent[-1] == VelocityBodyCmd()
    records = read_log(tmp_path / "log.jsonl")
    last_state = [r for r in records if r["type"] == "state"][-1]
    assert last_state["to"] == "HOLDING" and "tracker exploded" in last_state["reason"]
    assert records[-1]["type"] == "end" and "tracker exploded" in records[-1]["error"]


def test_refused_follow_raises_and_flies_nothing(tmp_path: Path) -> None:
    link = FakeLink()
    link.refuse = True
    pipe = Pipeline(_config(box="100,40,40,40", auto_follow=True), link=link, source=ListSource(_frames(5)),
                    tracker=BoxTracker(), out_dir=tmp_path)
    from flight.control.types import CommandRejected

    with pytest.raises(CommandRejected):
        pipe.run()
    assert all(c.is_zero() for c in link.sent)
    assert "FOLLOWING" not in [r["to"] for r in read_log(tmp_path / "log.jsonl") if r["type"] == "state"]


def test_pilot_takeover_disengages_for_good(tmp_path: Path) -> None:
    link = FakeLink()
    gate = threading.Event()
    pipe = Pipeline(_config(box="100,40,40,40", auto_follow=True), link=link, source=ListSource(_frames(30), gate),
                    tracker=BoxTracker(), out_dir=tmp_path)

    def pilot() -> None:
        try:
            _wait_for_state(pipe, "FOLLOWING")
            link.events.pilot_takeover.set()
        finally:
            gate.set()

    threading.Thread(target=pilot, daemon=True).start()
    pipe.run(end_action="hold")
    names = [r["to"] for r in read_log(tmp_path / "log.jsonl") if r["type"] == "state"]
    assert names[-1] == "DISENGAGED" and "FOLLOWING" not in names[names.index("DISENGAGED"):]
    assert link.calls.count("start_follow") == 1


class LiveSource(ListSource):
    """A camera stand-in: a new frame every `interval_s` into a lossy mailbox, stamped with the pipeline clock."""

    def __init__(self, n: int, interval_s: float, lossless: bool = False) -> None:
        super().__init__(_frames(1) * n)
        self.interval_s = interval_s
        self.mailbox = FrameMailbox(lossless=lossless)
        self.clock = time.monotonic

    def _run(self) -> None:
        t0 = time.monotonic()
        for i, img in enumerate(self.frames):
            delay = t0 + i * self.interval_s - time.monotonic()
            if delay > 0:
                time.sleep(delay)
            if not self.mailbox.put(Frame(img, i, self.clock(), i * self.interval_s), timeout_s=10.0):
                break
        self.mailbox.close()


class SlowTracker(BoxTracker):
    """Takes `work_s` per frame (slower than the camera) and notes each frame's age when tracking starts."""

    def __init__(self, clock, work_s: float) -> None:
        super().__init__()
        self.clock = clock
        self.work_s = work_s
        self.ages_s: list[float] = []

    def track(self, frame, timestamp_s=None) -> TrackResult:
        self.ages_s.append(self.clock() - timestamp_s)
        time.sleep(self.work_s)
        return super().track(frame, timestamp_s)


@pytest.mark.parametrize(("max_age_ms", "lossless"), [(15.0, False), (0.0, False), (15.0, True)])
def test_a_stale_newest_frame_is_passed_over_for_the_next_one(tmp_path, max_age_ms, lossless):
    config = validate_dict({
        "station": "unit",
        "camera": {"width_px": W, "height_px": H},
        "source": {"max_frame_age_ms": max_age_ms},
        "target": {"box": "100,40,40,40", "auto_follow": True},
        "control": {"schedule": "per_frame"},
        "recording": {"video": False, "plots": False},
    })
    source = LiveSource(45, interval_s=0.04, lossless=lossless)  # 25 fps; the tracker needs 50 ms a frame
    pipe = Pipeline(config, link=FakeLink(), source=source, tracker=BoxTracker(), out_dir=tmp_path)
    source.clock = pipe.clock
    pipe.tracker = tracker = SlowTracker(pipe.clock, work_s=0.05)
    summary = pipe.run()
    if max_age_ms > 0 and not lossless:
        assert pipe.frames_skipped_stale >= 3
        assert summary["frames_skipped_stale"] == pipe.frames_skipped_stale
        # frames start tracking fresh: at most the configured age, plus scheduling slack on a loaded machine
        assert float(np.median(tracker.ages_s)) <= 0.015
    else:
        assert pipe.frames_skipped_stale == 0
    if lossless:
        assert source.mailbox.dropped == 0


class _TakenFromHold:
    """A ReacquireUnit stand-in: a proposal was taken from the lost-target hold, follow should re-engage."""

    score_threshold = 0.5

    def __init__(self) -> None:
        self.engage_wanted = True

    def note(self, *args) -> None:
        pass

    def step(self, *args) -> bool:
        return False

    def on_transition(self, tr) -> None:
        pass

    def settle(self) -> None:
        pass

    def close(self) -> None:
        pass


@pytest.mark.parametrize("gated", [True, False])
def test_a_take_from_the_lost_hold_re_engages_only_on_a_box_the_resume_check_let_through(tmp_path: Path,
                                                                                         gated: bool) -> None:
    """A result the resume check held back (tracking.gated) is no box to engage on: start_follow would refuse it
    and nothing would try again; the request waits for a result that passes."""
    from app.state import AppState

    pipe = Pipeline(_config(), link=FakeLink(), source=ListSource([]), tracker=BoxTracker(), out_dir=tmp_path)
    pipe.connected()
    pipe.sm.to(AppState.HOLDING, "target lost for 10.0 s: hold")
    unit = _TakenFromHold()
    pipe.reacquire = unit
    engaged = threading.Event()
    pipe._reengage = engaged.set  # type: ignore[method-assign]
    pipe.tracking.gated = gated
    frame = Frame(_frames(1)[0], 0, time.monotonic(), 0.0)
    pipe._reacquire_step(frame, TrackResult(BoxXYWH(110, 50, 20, 20), 0.9, 1, 0.0))
    assert engaged.wait(2.0) is not gated
    assert unit.engage_wanted is gated  # still wanted: the next trusted result re-engages
