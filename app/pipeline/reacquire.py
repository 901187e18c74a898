"""Re-acquisition in the application: while the target is lost (LOST, and HOLDING after a lost-target hold; never
after a pilot takeover, an operator stop or abort, a video stall or a cleared target) the tracking thread runs
`tracker.reacquire.Reacquirer` on each new frame, and the station's `control.follow.lost.reacquire` decides what
a proposal does (the modes, the hop and slide checks: docs/module_notes.md, app.pipeline.reacquire).
"""
from __future__ import annotations

import logging
import math
import threading
from collections import deque
from collections.abc import Callable
from concurrent.futures import Future, ThreadPoolExecutor
from concurrent.futures import TimeoutError as FutureTimeout
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from app.pipeline.hop import HOP_VERIFY_DROP, Hop, jumped
from app.pipeline.prediction import TurnAwarePrediction, image_velocity, turn_aware_prediction
from app.priority import SEARCH_NICE, lower_thread_priority
from app.recording import FlightLog
from app.state import AppState, Transition
from tracker.types import BoxXYWH, TrackResult

if TYPE_CHECKING:
    from flight.control.types import CameraModel
    from tracker.reacquire import Proposal, ReacquireConfig

log = logging.getLogger(__name__)

S = AppState
CONFIRM_TIMEOUT_S = 10.0  # mission s a confirm proposal waits for the operator
LOST_HOLD_PREFIX = "target lost for"  # the control loop's reason for the lost-target hold (control.py)
BOX_LAG_S = 0.3  # the search starts from the trusted box this long before the last one
VELOCITY_WINDOW_S = 1.0  # the image velocity over the last trusted boxes of this span
LOSS_WINDOW_S = 0.5  # the template check's median over this span is the verification loss signal
LOSS_VERIFY_DROP = 0.12  # lost below the reference check (REF_*) minus this ...
LOSS_VERIFY_MIN = 0.5  # ... or below this
REF_SPAN_S = 1.5  # the reference check: the median of the trusted results' checks over this span, ending ...
REF_LAG_S = LOSS_WINDOW_S  # ... this long before the last trusted one (not the window it is compared with), so
# it follows the slow change of a target's look as the view turns (an orbit: 0.93 -> 0.58 over 20 s) and a
# loss, a step within a frame or two, still stands out
REF_MIN_CHECKS = 5  # fewer checks than this in that span (the first seconds of a follow): the median of all
PROBATION_S = 2.0  # after a taken proposal, for this long (capture s), each result must pass the proposal's own
# template check to reach the controller, through the return to FOLLOWING (the target may hide again at once, with
# a look-alike beside it that the tracker slides onto without a jump)
GRACE_S = 1.5  # confirm: a candidate this soon after the last good box (capture s; the controller's own
GRACE_SIZES = 0.5  # lost_hover_s default) and within this many target sizes of where the target should be is
# taken without asking, as the controller's own "target seen again" would have; never after a hop or a hold
SETTLE_TIMEOUT_S = 2.0  # the longest a state change waits for a search step still running beside the loop
DECISIONS = ("accepted", "rejected", "expired", "logged")


@dataclass(frozen=True)
class _Job:
    """A search step running beside the tracking loop: its frame, that frame's capture time, and the search it
    belongs to (ReacquireUnit._generation when it was handed over)."""

    future: Future
    frame_bgr: np.ndarray
    capture_s: float
    generation: int


@dataclass(frozen=True)
class Pending:
    """A proposal shown to the operator (box in frame pixels, updated while the candidate holds)."""

    proposal: Proposal
    proposed_s: float
    expires_s: float


class ReacquireUnit:
    """The application's side of re-acquisition (see the module docstring). `step()`, `settle()` and `close()`
    run on the tracking thread; `decide()` may be called from any thread and is applied on the next frame.
    `beside`: the search's crops run on their own worker thread (a live source)."""

    def __init__(self, tracker: object, policy: str, config: ReacquireConfig, flog: FlightLog,
                 clock: Callable[[], float], score_threshold: float, timeout_s: float = CONFIRM_TIMEOUT_S,
                 beside: bool = False, camera: CameraModel | None = None,
                 heading_at: Callable[[float], float] | None = None) -> None:
        self.policy = policy
        self.camera = camera  # with heading_at (capture s -> vehicle heading deg): the search predicts the target
        self.heading_at = heading_at  # through the camera's own turn (app.pipeline.prediction)
        # confirm asks someone: False where no operator can answer (no ground station, no terminal console), so a
        # candidate outside the grace is logged once instead of waiting for a confirmation that cannot come
        self.operator_attached = True
        self.beside = beside
        self._executor: ThreadPoolExecutor | None = None  # the worker thread, started at the first search step
        self._job: _Job | None = None  # the step running beside the loop
        self._generation = 0  # bumped whenever the search stops or starts: an older step's result is dropped
        self._search_generation = -1  # the generation the search was started at (stale: it has been ended)
        self.flog = flog
        self.clock = clock
        self.score_threshold = score_threshold
        self.timeout_s = timeout_s
        self.supported = all(hasattr(tracker, m) for m in ("search", "search_crop_px", "resume"))
        from tracker.reacquire import (
            Reacquirer,  # torch (~1.5 s): the run modes' --help and argument errors answer without it
        )

        self.search = Reacquirer(tracker, config) if self.supported else None  # type: ignore[arg-type]
        self._lock = threading.Lock()
        self._armed = False  # the target is lost and a search is allowed
        self._from_hold = False  # lost-target hold: a taken proposal re-engages through start_follow
        self._ended = False  # rejected: no more proposals for this loss
        self._good: deque[tuple[float, BoxXYWH]] = deque(maxlen=90)  # (capture s, box) of trusted results
        self._verifications: deque[tuple[float, float]] = deque(maxlen=600)  # (capture s, template check) of
        # trusted results: the reference check
        self._resumed = False  # a proposal was taken since the loss: the resumed tracker's results are trusted
        self._probation_until: float | None = None  # capture s: until then results need the proposal's check
        self._window: deque[tuple[float, float]] = deque()  # (capture s, template check) while following
        self._trusted = True  # the last result passed trusts()
        self._track: deque[tuple[float, BoxXYWH]] = deque(maxlen=90)  # (capture s, box): the tracker's last results
        self.hop: Hop | None = None  # the tracker hopped off the target (None: no hop since the last trusted box)
        self._frame_wh = (0, 0)
        self.pending: Pending | None = None
        self._decision: tuple[bool, str] | None = None
        self._logged: BoxXYWH | None = None  # the box last logged (off): a candidate that holds is logged once
        self.engage_wanted = False  # a proposal was taken from HOLDING: the pipeline re-engages on a valid obs
        self.counts = {"proposals": 0, "accepted": 0, "rejected": 0, "expired": 0, "logged": 0, "searches": 0,
                       "search_frames": 0, "busy_frames": 0, "hops": 0, "slides": 0}
        self.take_times_s: list[float] = []  # mission s of each taken proposal
        self._search_from_s: float | None = None  # capture s of the box the current search started from

    # --- what the pipeline tells it -------------------------------------------------------------------------
    def note(self, result: TrackResult | None, state: AppState, capture_s: float) -> None:
        """Each tracked frame: trusted results while following (the search starts from them)."""
        if (state == S.FOLLOWING and self._trusted and result is not None and result.ok and result.box is not None
                and result.score >= self.score_threshold):
            self._good.append((capture_s, result.box))
            if math.isfinite(result.verification):
                self._verifications.append((capture_s, float(result.verification)))

    def reference_verification(self) -> float | None:
        """The follow's own template check: the median over REF_SPAN_S of trusted results ending REF_LAG_S before
        the last one (all of them while that span holds fewer than REF_MIN_CHECKS); None before any."""
        if not self._verifications:
            return None
        end_s = self._verifications[-1][0] - REF_LAG_S
        values = sorted(v for t, v in self._verifications if end_s - REF_SPAN_S <= t <= end_s)
        if len(values) < REF_MIN_CHECKS:
            values = sorted(v for _, v in self._verifications)
        return values[len(values) // 2]

    def trusts(self, result: TrackResult) -> bool:
        """Whether the tracker's own result may reach the controller (see the module docstring)."""
        with self._lock:  # the state listener (control thread) clears the window
            self._trusted = self._judge(result)
            return self._trusted

    def _judge(self, result: TrackResult) -> bool:
        if self.search is None or result.box is None:
            return True
        if self._resumed:
            return self._judge_resumed(result)
        ref = self.reference_verification()
        t = result.timestamp_s if result.timestamp_s is not None else 0.0
        hopped = jumped(self._track, t, result.box)
        hop = self.hop
        if hop is None and hopped:
            self.hop = self._new_hop(t, result)
        if hopped:  # the tracker is on something else now: its track starts afresh
            self._track.clear()
        self._track.append((t, result.box))
        if hop is None and hopped:
            return False
        v = float(result.verification)
        if hop is not None:
            if not hop.back_on_track(t, result.box, ref is not None and math.isfinite(v)
                                     and v >= ref - LOSS_VERIFY_DROP):
                hop.follow_decoy(t, result.box, not hopped and result.score >= self.score_threshold)
                return False
            self.hop = None  # a false alarm: trusted again, on the track it left
            self._track = deque([*hop.before, *hop.back], maxlen=self._track.maxlen)
        if not self._armed:
            if not math.isfinite(v) or ref is None:
                return True
            if v < ref - HOP_VERIFY_DROP or (self._on_probation(t) and v < self._floor(ref)):
                return False
            median, n = self._window_median(t, v)
            return n < 3 or median >= max(LOSS_VERIFY_MIN, ref - LOSS_VERIFY_DROP)
        if not math.isfinite(v):
            return False
        if self._search_live() and not self.search.within_reach(result.box, t):
            return False
        return v >= self._floor(ref)

    def _floor(self, ref: float | None) -> float:
        cfg = self.search.config  # type: ignore[union-attr]
        return cfg.verify_min if ref is None else max(cfg.verify_min, ref - cfg.verify_margin)

    # --- the hop detector (app.pipeline.hop) -----------------------------------------------------------------
    def _confident(self, result: TrackResult) -> bool:
        cfg = self.search.config  # type: ignore[union-attr]
        return (result.score >= self.score_threshold and math.isfinite(result.verification)
                and result.verification >= cfg.verify_min)

    def _judge_resumed(self, result: TrackResult) -> bool:
        """After a taken proposal the resumed tracker is trusted while its result passes the proposal's own
        template check, until its box jumps off the re-acquired track (the target hid again with a look-alike
        beside it: a hop as while following) or its check stays under that floor for LOSS_WINDOW_S (it slid off
        the target: the search goes on, and a confident box it slid onto is a look-alike)."""
        t = result.timestamp_s if result.timestamp_s is not None else 0.0
        if jumped(self._track, t, result.box):  # type: ignore[arg-type]
            self.hop = self._new_hop(t, result, resumed=True)
            self._end_resume(t, result)
            return False
        self._track.append((t, result.box))  # type: ignore[arg-type]
        v, ref = float(result.verification), self.reference_verification()
        if not math.isfinite(v) or ref is None:
            return True
        floor = self._floor(ref)
        median, n = self._window_median(t, v)
        if n >= 3 and median < floor:
            decoy = result.box if self._confident(result) else None
            self.hop = Hop(t, (), decoy=decoy)
            self.counts["slides"] += 1
            self.flog.write({"type": "event", "t_s": self.clock(), "event": "tracker_slide", "capture_s": round(t, 3),
                             "box": [round(x, 1) for x in result.box.as_tuple()],  # type: ignore[union-attr]
                             "look_alike": decoy is not None, "verification": round(v, 4),
                             "floor": round(floor, 4)})
            self._end_resume(t, result)
            return False
        return v >= floor

    def _end_resume(self, t: float, result: TrackResult) -> None:
        """The resumed tracker left the re-acquired target: the search goes on, from the last trusted box (and a
        take from the lost-target hold no longer re-engages)."""
        self._resumed = False
        self.engage_wanted = False
        self._probation_until = None
        self._window.clear()
        self._track.clear()
        self._track.append((t, result.box))  # type: ignore[arg-type]

    def _window_median(self, t: float, v: float) -> tuple[float, int]:
        """Add one template check to the LOSS_WINDOW_S window; its median and how many values it holds."""
        self._window.append((t, v))
        while self._window and self._window[0][0] < t - LOSS_WINDOW_S:
            self._window.popleft()
        values = sorted(value for _, value in self._window)
        return values[len(values) // 2], len(values)

    def _on_probation(self, t: float) -> bool:
        return self._probation_until is not None and t <= self._probation_until

    def _new_hop(self, t: float, result: TrackResult, resumed: bool = False) -> Hop:
        if self._armed and not resumed:  # lost already: the track it left was not the target's
            hop = Hop(t, ())
        else:
            hop = Hop(t, tuple(self._track), decoy=result.box if self._confident(result) else None)
        self.flog.write({"type": "event", "t_s": self.clock(), "event": "tracker_hop", "capture_s": round(t, 3),
                         "box": [round(v, 1) for v in result.box.as_tuple()],  # type: ignore[union-attr]
                         "look_alike": hop.decoy is not None, "while_lost": self._armed,
                         "verification": round(float(result.verification), 4)})
        self.counts["hops"] += 1
        return hop

    def avoid(self, t: float) -> tuple[BoxXYWH, ...]:
        """Boxes known not to be the target at capture time `t` (the look-alike of a hop)."""
        return self.hop.avoid(t) if self.hop is not None else ()

    def _start_point(self, frame_wh: tuple[int, int]) -> tuple[BoxXYWH, tuple[float, float], float,
                                                               TurnAwarePrediction | None] | None:
        """(box, image velocity px/s, its capture s, the prediction through the camera's turn where the headings
        are known) to search from, or None before any trusted box."""
        if not self._good:
            return None
        t_last = self._good[-1][0]
        t_box, box = next(((t, b) for t, b in reversed(self._good) if t <= t_last - BOX_LAG_S), self._good[0])
        centres = [(t, b.center) for t, b in self._good if t_box - VELOCITY_WINDOW_S <= t <= t_box]
        predict = None
        if self.camera is not None and self.heading_at is not None:
            predict = turn_aware_prediction(self.camera, self.heading_at, frame_wh, centres,
                                            self.search.config.predict_horizon_s)  # type: ignore[union-attr]
        return box, image_velocity(centres), t_box, predict

    def on_transition(self, tr: Transition) -> None:
        """State listener: arm on LOST, keep armed through the lost-target hold, disarm on anything else."""
        with self._lock:
            if tr.to_state == S.LOST:
                self._arm(from_hold=False)
            elif (tr.to_state == S.HOLDING and tr.from_state == S.LOST and self._armed
                  and tr.reason.startswith(LOST_HOLD_PREFIX)):
                self._from_hold = True
            else:  # following again after a taken proposal: the re-acquired track and its probation go on
                self._disarm(keep_track=tr.to_state == S.FOLLOWING and self._resumed)

    def cancel(self) -> None:
        """An operator stop, abort or cleared target: no re-acquisition until the target is lost again."""
        with self._lock:
            self._disarm()

    def _arm(self, from_hold: bool) -> None:
        if not self._armed:
            self._armed, self._from_hold, self._ended, self._resumed = True, from_hold, False, False
            self._window.clear()  # the hop (if any) and the track stay: they tell what the tracker is on

    def _disarm(self, keep_track: bool = False) -> None:
        self._armed = False
        self._from_hold = False
        self._resumed = False
        self._window.clear()
        if not keep_track:
            self._track.clear()
            self._probation_until = None
        self.hop = None
        self._decision = None
        self.engage_wanted = False
        self.pending = None
        self._stop_search()

    def _stop_search(self) -> None:
        """End the current search (from any thread). With a step still running beside the loop, the search is
        stopped once it has finished (`_end_stale_search`), never under the worker's feet; its result is dropped."""
        self._generation += 1
        if self._job is None or self._job.future.done():
            self._end_stale_search()

    def _search_live(self) -> bool:
        """The search runs and has not been ended (one ended while its step ran is stopped later)."""
        return self.search is not None and self.search.active and self._search_generation == self._generation

    def _end_stale_search(self) -> None:
        if self.search is not None and self.search.active and self._search_generation != self._generation:
            self.search.stop()

    @staticmethod
    def _dropped(job: _Job) -> None:
        """A finished step of an ended search: its proposal is moot, and so is its failure (logged)."""
        exc = job.future.exception()
        if exc is not None:
            log.warning("a dropped re-acquisition search step failed: %s: %s", type(exc).__name__, exc)

    def settle(self) -> None:
        """Wait for a search step running beside the loop and drop its result (a failure is logged): before
        anything else touches the tracker (a new selection, a swap)."""
        job, self._job = self._job, None
        if job is None:
            return
        try:
            job.future.exception(timeout=SETTLE_TIMEOUT_S)  # waits; a failure is logged below, not raised
        except FutureTimeout:
            log.error("a re-acquisition search step was still running after %.1f s", SETTLE_TIMEOUT_S)
            return
        self._dropped(job)
        with self._lock:
            self._end_stale_search()

    def close(self) -> None:
        """The run is over: wait for the worker thread to finish its step and end it."""
        self.settle()
        if self._executor is not None:
            self._executor.shutdown(wait=True)
            self._executor = None

    def decide(self, accept: bool, by: str) -> None:
        """The operator's answer to the pending proposal (applied on the next frame); ValueError without one."""
        with self._lock:
            if self.pending is None:
                raise ValueError("no re-acquisition candidate is waiting for a decision")
            self._decision = (bool(accept), by)

    # --- per frame ------------------------------------------------------------------------------------------
    def step(self, frame_bgr: np.ndarray, now_s: float, capture_s: float | None = None) -> bool:
        """One frame of the search while armed (`now_s`: mission s for the confirm timeout, `capture_s`: the
        frame's capture time, for the predicted position); True when a proposal was taken this frame. Beside the
        loop, the frame is handed to the worker when it is free, and a finished step's proposal is acted on."""
        capture_s = now_s if capture_s is None else capture_s
        with self._lock:
            job = self._job
            if job is not None:
                if not job.future.done():
                    if self._armed:
                        self.counts["busy_frames"] += 1  # the last frame's step still runs: none for this one
                    return False
                self._job = None
                if job.generation != self._generation:  # its search was ended (or restarted) while it ran
                    self._dropped(job)
                    job = None
            self._end_stale_search()
            if not self._armed or self._ended or self._resumed or self.search is None:
                return False
            found = job.future.result() if job is not None else None  # a step that failed fails the run here
            h, w = frame_bgr.shape[:2]
            if not self.search.active:
                start = self._start_point((w, h))
                if start is None:
                    return False
                box, velocity, t_box, predict = start
                self._generation += 1
                self.search.start(box, (w, h), self.reference_verification(), velocity_px_s=velocity,
                                  timestamp_s=t_box, predict=predict)
                self._search_generation = self._generation
                self._search_from_s = t_box
                self.counts["searches"] += 1
                self._logged = None
            if self.pending is not None:
                taken = self._pending_step(frame_bgr, now_s, capture_s)
                if taken is not None:
                    return taken
            current = job is not None and job.generation == self._generation
            if current and self._found(job.frame_bgr, found, now_s, job.capture_s):  # type: ignore[union-attr]
                return True  # taken on the frame it was found in
            if not self.search.active:
                return False
            avoid = self.avoid(capture_s)
            self.counts["search_frames"] += 1
            if self.beside:
                self._submit(frame_bgr, capture_s, avoid)
                return False
            return self._found(frame_bgr, self.search.step(frame_bgr, capture_s, avoid=avoid), now_s, capture_s)

    def _submit(self, frame_bgr: np.ndarray, capture_s: float, avoid: tuple[BoxXYWH, ...]) -> None:
        if self._executor is None:
            self._executor = ThreadPoolExecutor(max_workers=1, thread_name_prefix="reacquire-search",
                                                initializer=lower_thread_priority, initargs=(SEARCH_NICE,))
        search = self.search
        assert search is not None
        future = self._executor.submit(search.step, frame_bgr, capture_s, avoid)
        self._job = _Job(future, frame_bgr, capture_s, self._generation)

    def _found(self, frame_bgr: np.ndarray, proposal: Proposal | None, now_s: float, capture_s: float) -> bool:
        """A step's proposal (of this frame's search): the shown candidate follows it, or it is proposed."""
        if proposal is None:
            return False
        if self.pending is not None:  # the shown candidate follows the target
            self.pending = Pending(proposal, self.pending.proposed_s, self.pending.expires_s)
            return False
        return self._propose(frame_bgr, proposal, now_s, capture_s)

    def _pending_step(self, frame_bgr: np.ndarray, now_s: float, capture_s: float) -> bool | None:
        pending = self.pending
        assert pending is not None and self.search is not None
        decision, self._decision = self._decision, None
        if decision is not None:
            accept, by = decision
            self.pending = None
            if accept:
                self._take(frame_bgr, pending.proposal, now_s, by, capture_s)
                return True
            self._record("rejected", pending.proposal, now_s, by)
            self._ended = True
            self._stop_search()
            return False
        if now_s >= pending.expires_s:
            self.pending = None
            self._record("expired", pending.proposal, now_s, "timeout")
            self._stop_search()  # searched afresh from the last trusted box on the next frame
            return False
        return None

    def _in_grace(self, proposal: Proposal, capture_s: float) -> bool:
        """confirm: a momentary loss found again where the target should be (see GRACE_S)."""
        if self.hop is not None or self._from_hold or self._search_from_s is None:
            return False
        size_px = max(proposal.box.w, proposal.box.h)
        return capture_s - self._search_from_s <= GRACE_S and proposal.distance_px <= GRACE_SIZES * size_px

    def _propose(self, frame_bgr: np.ndarray, proposal: Proposal, now_s: float,
                 capture_s: float | None = None) -> bool:
        logged = self._logged
        if logged is not None and _near(proposal.box, logged):
            self._logged = proposal.box  # the same candidate, still holding: logged once
            return False
        self.counts["proposals"] += 1
        self.flog.write({"type": "event", "t_s": now_s, "event": "reacquire_proposal", "policy": self.policy,
                         **_proposal_fields(proposal)})
        capture_s = now_s if capture_s is None else capture_s
        grace = self.policy == "confirm" and self._in_grace(proposal, capture_s)
        asks = self.policy == "confirm" and not grace and self.operator_attached
        what = {"auto": "taken (auto)", "off": "logged only (policy off)"}.get(self.policy) or (
            "taken: a momentary loss (grace)" if grace else
            f"confirm within {self.timeout_s:g} s: y / n on the terminal, Accept / Reject on the web page, or a "
            "TRACK_RECTANGLE on it" if asks else "logged only: no operator is attached to confirm it")
        log.info("re-acquisition candidate %s (verification %.2f, %d frames): %s",
                 [round(v, 1) for v in proposal.box.as_tuple()], proposal.verification, proposal.frames_held, what)
        if self.policy == "auto":
            self._take(frame_bgr, proposal, now_s, "auto", capture_s)
            return True
        if grace:
            self._take(frame_bgr, proposal, now_s, "grace", capture_s)
            return True
        if asks:
            self.pending = Pending(proposal, now_s, now_s + self.timeout_s)
            return False
        if self.policy == "confirm":  # nobody could ever answer: said once, like policy off
            self._logged = proposal.box
            self._record("logged", proposal, now_s, "no operator attached")
            return False
        self._logged = proposal.box
        self._record("logged", proposal, now_s, "policy off")
        return False

    def _take(self, frame_bgr: np.ndarray, proposal: Proposal, now_s: float, by: str, capture_s: float) -> None:
        """Resume the tracker at the proposal (`now_s`: mission s for the log; `capture_s`: its frame's capture
        time, the time base of the tracker's results)."""
        assert self.search is not None
        self.search.accept(frame_bgr, proposal)
        self._record("accepted", proposal, now_s, by)
        self.take_times_s.append(now_s)
        self._resumed = True
        self._window.clear()
        self._probation_until = capture_s + PROBATION_S
        self._track.clear()
        self._track.append((capture_s, proposal.box))  # the re-acquired track starts at the taken box
        self.hop = None
        self.engage_wanted = self._from_hold

    def _record(self, decision: str, proposal: Proposal, now_s: float, by: str) -> None:
        self.counts[decision] += 1
        self.flog.write({"type": "event", "t_s": now_s, "event": "reacquire_decision", "decision": decision,
                         "by": by, **_proposal_fields(proposal)})

    # --- read back ------------------------------------------------------------------------------------------
    @property
    def searching(self) -> bool:
        return self._armed and not self._ended and self._search_live()

    def candidate(self, frame_wh: tuple[int, int], now_s: float) -> dict | None:
        """The candidate waiting for the operator (normalized box), for status panels and MAVLink; None."""
        pending = self.pending
        if pending is None or frame_wh[0] <= 0 or frame_wh[1] <= 0:
            return None
        b = pending.proposal.box
        w, h = frame_wh
        return {"box_norm": [b.x / w, b.y / h, b.w / w, b.h / h], "score": pending.proposal.score,
                "verification": pending.proposal.verification, "frames_held": pending.proposal.frames_held,
                "expires_in_s": max(0.0, pending.expires_s - now_s)}

    def summary(self) -> dict:
        return {"policy": self.policy, "supported": self.supported, **self.counts}


def _near(a: BoxXYWH, b: BoxXYWH) -> bool:
    (ax, ay), (bx, by) = a.center, b.center
    return math.hypot(ax - bx, ay - by) <= max(b.w, b.h)


def _proposal_fields(p: Proposal) -> dict:
    return {"box": [round(v, 2) for v in p.box.as_tuple()], "score": round(p.score, 4),
            "verification": round(p.verification, 4), "frames_held": p.frames_held,
            "distance_px": round(p.distance_px, 1), "search_frames": p.steps}
