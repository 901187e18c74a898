"""The Pipeline: wires the tracking loop, the control loop, the link-event monitor and the run's bookkeeping and
records; implements the operator-control seam (app.operator.OperatorControl), status() and the run's life cycle.

Threads: the source (ingest or synthetic world) fills a latest-frame mailbox; `run()`'s thread tracks each
newest frame; a control thread steps the controller at `control.rate_hz` on the newest observation (or once per
tracked frame with `control.schedule: per_frame`); the link streams setpoints on its own thread. All times the
controller sees are on the mission clock: (wall monotonic - start) x time_scale (the simulator's speed-up; 1 on
a real vehicle). Any exception anywhere ends in the link's safe stop (zero velocity, then hold).
"""
from __future__ import annotations

import logging
import math
import threading
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np

from app.config import StationConfig
from app.errors import OperatorRefused, PipelineError
from app.ingest import Frame, FrameSource
from app.operator import OperatorStatus, flight_figures
from app.pipeline.bookkeeping import FrameRate, FreshFramePicker, LatencyBook
from app.pipeline.control import ControlLoop
from app.pipeline.engagement import Engagement
from app.pipeline.gimbal import GimbalLoop
from app.pipeline.link_events import FOLLOW_STATES, LinkEventMonitor
from app.pipeline.ports import MissionClock, PipelineLink
from app.pipeline.reacquire import ReacquireUnit
from app.pipeline.records import RunRecords, add_stage_times, frame_record, setpoint_rate_hz, setpoint_timing
from app.pipeline.tracking import BoxPx, TrackingLoop, checked_selection
from app.state import AppState, StateMachine, Transition
from app.stopping import StopSignal, deferred_signals, stop_under_way
from flight.control.follow_config import FollowConfig
from flight.control.types import FlightLinkError
from tracker.types import Tracker, TrackResult

log = logging.getLogger(__name__)

S = AppState


SEARCH_SHARE = 0.5  # of the frame interval, for a frame's lost-target search crops (tracker.reacquire budget_ms)


class Pipeline:
    """One run of the application. Implements app.operator.OperatorControl (thread-safe).

    `source` may be given after construction (`pipe.source = ...`, before `run()`): sources that stamp frames
    on the pipeline's mission clock need `pipe.clock` first."""

    def __init__(
        self,
        config: StationConfig,
        *,
        link: PipelineLink,
        source: FrameSource | None,
        tracker: Tracker,
        out_dir: Path,
        time_scale: float = 1.0,
        follow_config: FollowConfig | None = None,
        auto_box_from_truth: bool = False,
        on_tick: Callable[[Pipeline], None] | None = None,
        extra_summary: Callable[[], dict] | None = None,
    ) -> None:
        self.config = config
        self.link = link
        self.source = source
        self.out_dir = Path(out_dir)
        self.time_scale = float(time_scale)
        self.follow_config = follow_config if follow_config is not None else config.follow_config()
        self.camera = config.camera.model()
        self.on_tick = on_tick
        self.extra_summary = extra_summary
        self.mission_clock = MissionClock(self.time_scale)
        self.sm = StateMachine(self.clock)
        self._lock = threading.RLock()  # control state, operator calls
        self._stop = threading.Event()
        self._new_obs = threading.Event()
        self._listeners: list[Callable[[OperatorStatus], None]] = []
        self._error: BaseException | None = None
        self._control_thread: threading.Thread | None = None
        self.end_reason = ""  # why the run ended (source ended, mission time, operator quit, signal, error)
        self.frames_processed = 0
        self.summary: dict = {}
        self.records = RunRecords(self.out_dir, config, self.follow_config)
        self.flog = self.records.flog
        self.book = LatencyBook()
        self.rate = FrameRate()
        self.picker = FreshFramePicker(config.source.max_frame_age_ms, self.time_scale, self.clock)
        self.tracking = TrackingLoop(tracker, config.target, config.tracker.min_box_px,
                                     (self.camera.width_px, self.camera.height_px), self._lock, auto_box_from_truth)
        self.monitor = LinkEventMonitor(link, self.sm)
        self.control = ControlLoop(
            control=config.control, follow_config=self.follow_config, camera=self.camera, link=link,
            clock=self.mission_clock, sm=self.sm, lock=self._lock, tracking=self.tracking, monitor=self.monitor,
            book=self.book, flog=self.flog, leave=self._leave, source_idle_s=self._source_idle_s,
            gimbal=GimbalLoop(config.gimbal.model(), self.camera, link, self.flog, self.follow_config.score_threshold))
        self.engagement = Engagement(link=link, sm=self.sm, lock=self._lock, tracking=self.tracking,
                                     control=self.control, monitor=self.monitor, flog=self.flog,
                                     clock=self.mission_clock)
        self.reacquire = self._reacquire_unit(tracker)
        self.tracking.gate = lambda result: self.reacquire.trusts(result)
        self.sm.add_listener(self._on_transition)

    # --- wiring ---------------------------------------------------------------------------------------------
    @property
    def tracker(self) -> Tracker:
        return self.tracking.tracker

    @tracker.setter
    def tracker(self, tracker: Tracker) -> None:
        self.reacquire.close()  # its search step, if one runs beside the loop, ends before the swap
        self.tracking.tracker = tracker
        self.reacquire = self._reacquire_unit(tracker)

    def _reacquire_unit(self, tracker: Tracker) -> ReacquireUnit:
        from tracker.reacquire import ReacquireConfig  # torch (~1.5 s), as the unit's search: not at import

        values = dict(self.config.tracker.reacquire)
        # without the station's own budget_ms, the search crops of a frame may use SEARCH_SHARE of the frame
        # interval (the first crop always runs): beside the loop, about that share of the other core
        values.setdefault("budget_ms", SEARCH_SHARE * 1000.0 / self.config.source.fps)
        # a live source: the search's crops run beside the tracking loop; offline each frame waits for its step
        return ReacquireUnit(tracker, self.follow_config.lost.reacquire, ReacquireConfig.from_dict(values),
                             self.flog, self.clock, self.follow_config.score_threshold,
                             beside=self.config.source.pace != "asap", camera=self.camera,
                             heading_at=lambda capture_s: self.link.history.yaw_at(
                                 self.mission_clock.to_wall(capture_s)))

    @property
    def follow_started_mission_s(self) -> float | None:
        """When follow first started (mission s), None before."""
        return self.engagement.follow_started_mission_s

    @property
    def frames_skipped_stale(self) -> int:
        """Newest frames passed over for a fresher one (source.max_frame_age_ms)."""
        return self.picker.skipped_stale

    def clock(self) -> float:
        """Mission clock (s): wall monotonic since start times the simulator speed-up."""
        return self.mission_clock.now()

    def _source_idle_s(self) -> float | None:
        return self.source.mailbox.source_idle_s() if self.source is not None else None

    def _on_transition(self, tr: Transition) -> None:
        self.reacquire.on_transition(tr)
        self.flog.write({"type": "state", "t_s": tr.time_s, "from": tr.from_state.value, "to": tr.to_state.value,
                         "reason": tr.reason})
        self._notify()

    def _notify(self) -> None:
        if not self._listeners:
            return
        status = self.status()
        for cb in list(self._listeners):
            try:
                cb(status)
            except Exception:
                log.exception("status listener failed")

    # --- OperatorControl ------------------------------------------------------------------------------------
    def select_target(self, box_norm: tuple[float, float, float, float]) -> None:
        values = checked_selection(box_norm, self.tracking.frame_size_px, self.config.tracker.min_box_px)
        if self.sm.state == S.DISCONNECTED:
            raise OperatorRefused("select_target: not connected to the vehicle yet")
        self.tracking.request(values)  # applied by the tracking thread on the newest frame

    def start_follow(self, reason: str = "operator start") -> None:
        self.engagement.start_follow(reason)

    def set_follow_mode(self, mode: str) -> None:
        with self._lock:
            if self.sm.state in FOLLOW_STATES:
                raise OperatorRefused(f"set_follow_mode: stop follow before switching to {mode!r} (state "
                                      f"{self.sm.state.value}, mode {self.follow_config.mode})")
            self.follow_config = self.records.follow_config = self.control.set_mode(mode)
            self.records.desired_range_m = None
        self._notify()

    def _auto_follow(self) -> None:
        try:
            self.start_follow("auto-follow after lock-on")
        except Exception as exc:  # noqa: BLE001 - ends the run, which re-raises it after the safe stop
            self._error = exc
            self._stop.set()

    def stop_follow(self) -> None:
        self.reacquire.cancel()
        self._leave(S.HOLDING, "operator stop")

    def decide_reacquire(self, accept: bool, by: str = "operator") -> None:
        try:
            self.reacquire.decide(accept, by)
        except ValueError as exc:
            raise OperatorRefused(f"reacquire: {exc}") from None

    def clear_target(self) -> None:
        self.reacquire.cancel()
        with self._lock:
            self._leave(S.HOLDING, "target cleared")
            self.tracking.clear()  # the panel shows no box and no score of the old target
            if self.sm.state not in (S.DISCONNECTED, S.AWAITING_TARGET, S.DISENGAGED):
                self.sm.to(S.AWAITING_TARGET, "target cleared")

    def abort(self) -> None:
        self.reacquire.cancel()
        self.engagement.abort()

    def status(self) -> OperatorStatus:
        st = self.link.state()
        res = self.tracking.latest_result
        w, h = self.tracking.frame_size_px
        stats = self.link.stats()
        return OperatorStatus(
            state=self.sm.state.value,
            reason=self.sm.reason,
            box_norm=self.tracking.box_norm(),
            score=None if res is None else float(res.score),
            flight_mode=st.flight_mode,
            armed=bool(st.armed),
            relative_alt_m=None if not math.isfinite(st.relative_alt_m) else st.relative_alt_m,
            battery_remaining_frac=(None if not math.isfinite(st.battery_remaining_frac)
                                    else st.battery_remaining_frac),
            link_ok=not self.monitor.link_lost,
            setpoint_hz=float(stats.get("rate_hz") or 0.0),
            fps=self.rate.fps(),
            latency_ms=self.book.last_latency_ms,
            frame_width_px=w,
            frame_height_px=h,
            follow_mode=self.follow_config.mode,
            extra={**self._reacquire_status(w, h),
                   "flight": flight_figures(st, self.follow_config.limits.geofence_radius_m, self.command_in_force()),
                   "outrun": self._outrun_status()},
        )

    def _outrun_status(self) -> dict:
        """Whether the target outruns the vehicle now (while following), the operator's line, episodes so far."""
        active = self.control.outrun and self.sm.state in FOLLOW_STATES
        return {"active": active, "text": self.control.outrun_text() if active else "",
                "episodes": self.control.outrun_episodes}

    def _reacquire_status(self, w: int, h: int) -> dict:
        unit = self.reacquire
        return {"reacquire": {"policy": unit.policy, "searching": unit.searching,
                              "candidate": unit.candidate((w, h), self.clock())}}

    def latest_annotated_frame(self) -> np.ndarray | None:
        return self.records.latest_annotated

    def add_status_listener(self, callback: Callable[[OperatorStatus], None]) -> None:
        self._listeners.append(callback)

    # --- follow / hold --------------------------------------------------------------------------------------
    def _leave(self, new_state: AppState, reason: str, action: str = "hold") -> None:
        self.engagement.leave(new_state, reason, action)

    def command_in_force(self) -> dict[str, float] | None:
        """The command the vehicle is flying now: the last one sent while following; None when nothing is
        commanded (not following, HOLDING, DISENGAGED, after abort or link loss)."""
        if self.sm.state not in FOLLOW_STATES or not self.link.following:
            return None
        cmd = self.control.last_cmd
        return {"forward_m_s": cmd.forward_m_s, "right_m_s": cmd.right_m_s, "down_m_s": cmd.down_m_s,
                "yawspeed_deg_s": cmd.yawspeed_deg_s}

    def control_tick(self) -> None:
        """One controller step on the newest observation; also handles link events and video stalls."""
        self.control.tick()

    # --- tracking -------------------------------------------------------------------------------------------
    def _lock_on(self, frame: Frame, box_px: BoxPx, why: str) -> None:
        self.reacquire.settle()  # a search step beside the loop ends before the tracker takes a new template
        obs = self.tracking.initialize(frame, box_px)
        with self._lock:
            self.tracking.adopt(obs)
            if self.sm.state in FOLLOW_STATES:
                self.control.engage(obs, self.clock())
                self.flog.write({"type": "event", "t_s": self.clock(), "event": "target_changed", "box": box_px})
            else:
                self.sm.to(S.TRACKING, why)
        log.info("locked on %s (%s)", [round(v, 1) for v in box_px], why)

    def process_frame(self, frame: Frame) -> None:
        """Track one frame, publish its observation, record it (and step the controller when per_frame)."""
        taken_wall_s = time.monotonic()
        tracked_wall_s: float | None = None
        self.tracking.see(frame)
        self.control.stall.frame_arrived(self.clock())  # stall detection: when frames arrive, not when captured
        self.rate.tick(time.monotonic())
        track_ms = None
        result: TrackResult | None = None
        selection = self.tracking.take_request()
        if selection is not None:
            try:
                self._lock_on(frame, selection, "operator selection")
            except ValueError as exc:
                log.error("selection refused: %s", exc)
                self.tracking.select_error = str(exc)
        elif not self.tracking.locked and self.sm.state == S.AWAITING_TARGET and not self.tracking.auto_follow_done:
            initial = self.tracking.initial_box(frame)
            if initial is not None:
                self._lock_on(frame, initial[0], initial[1])
                if self.config.target.auto_follow:
                    self.tracking.auto_follow_done = True
                    threading.Thread(target=self._auto_follow, name="auto-follow", daemon=True).start()
        elif self.tracking.locked:
            result, track_ms = self.tracking.track(frame)
            tracked_wall_s = time.monotonic()
            self._new_obs.set()
            self._reacquire_step(frame, result)
        self.frames_processed += 1
        if self.config.control.schedule == "per_frame":
            # one controller step per tracked frame, before recording, so the record carries its own command
            self.control_tick()
            self._after_tick()
        self._record_frame(frame, result, track_ms, taken_wall_s, tracked_wall_s)
        self._flush_pending()

    def _reacquire_step(self, frame: Frame, result: TrackResult) -> None:
        """While the target is lost: one frame of the search (after tracking; beside the loop with a live source,
        app/pipeline/reacquire.py); a proposal taken from a lost-target hold re-engages through start_follow once
        the resumed tracker has a trusted box."""
        unit = self.reacquire
        unit.note(result, self.sm.state, frame.capture_time_s)
        unit.step(frame.image_bgr, self.clock(), frame.capture_time_s)
        if (unit.engage_wanted and result.ok and result.box is not None and result.score >= unit.score_threshold
                and not self.tracking.gated):  # a box the resume check held back is no box to engage on
            unit.engage_wanted = False
            if self.sm.state == S.HOLDING:
                threading.Thread(target=self._reengage, name="reacquire-engage", daemon=True).start()

    def _reengage(self) -> None:
        try:
            self.start_follow("target re-acquired")
        except Exception as exc:  # noqa: BLE001 - a refused re-engage leaves the vehicle holding, the run goes on
            log.error("re-acquired target: follow not resumed: %s", exc)
            self.flog.write({"type": "event", "t_s": self.clock(), "event": "reacquire_engage_refused",
                             "error": f"{type(exc).__name__}: {exc}"})

    def _after_tick(self) -> None:
        if self.on_tick is not None:
            self.on_tick(self)

    def _control_failed(self, exc: Exception) -> None:
        self._error = exc
        self._stop.set()

    def _record_frame(self, frame: Frame, result: TrackResult | None, track_ms: float | None,
                      taken_wall_s: float, tracked_wall_s: float | None) -> None:
        state = self.sm.state.value
        box, score = self.tracking.shown_box(result)
        record = frame_record(frame, state=state, box=box, score=score, track_ms=track_ms,
                              command=self.command_in_force(), phase=self.control.phase, vehicle=self.link.state())
        record.update(self.control.estimates())  # the controller's range estimate and target velocity
        if result is not None and self.tracking.gated:
            record["untrusted"] = True  # the box did not reach the controller (app/pipeline/reacquire.py)
        if result is not None and math.isfinite(result.verification):
            record["verification"] = round(float(result.verification), 4)  # the template check (the loss signal)
        self.records.with_desired_range(record, frame)
        self.records.overlay(frame, record, self.rate.fps(), self.book.last_latency_ms, wanted=bool(self._listeners))
        capture_wall_s = self.mission_clock.to_wall(frame.capture_time_s)
        add_stage_times(record, frame, capture_wall_s, taken_wall_s)
        self.book.add(record, frame.capture_time_s, capture_wall_s, tracked=result is not None,
                      tracked_wall_s=tracked_wall_s)
        self._notify()

    def _flush_pending(self, final: bool = False) -> None:
        """Write frame records once the setpoint carrying their command has been sent (their latency known)."""
        if not self.book.holding:
            return
        following = self.sm.state in FOLLOW_STATES
        for record in self.book.release(self.link.send_times(), time.monotonic(), following, final):
            self.flog.write(record)

    # --- the run --------------------------------------------------------------------------------------------
    def connected(self) -> None:
        self.sm.to(S.CONNECTED, f"link up ({self.link.backend_name}/{self.link.autopilot})")

    def _source(self) -> FrameSource:
        if self.source is None:
            raise PipelineError("the pipeline has no frame source (set pipe.source before run())")
        return self.source

    def run(self, duration_s: float | None = None, takeoff: Callable[[], None] | None = None,
            end_action: str | None = None) -> dict:
        """Run until the source ends, `duration_s` of mission time has passed while following, or stop();
        then `end_action` (hold, land, rtl, none). Returns the summary (also in self.summary / summary.json)."""
        started_wall = time.monotonic()
        try:
            source = self._source()
            warm_ms = self.tracking.warm_up()  # before frames flow: a fresh model's first calls are ~10x slower
            if warm_ms is not None:
                log.info("tracker warmed up in %.0f ms", warm_ms)
                self.flog.write({"type": "event", "t_s": self.clock(), "event": "tracker_warm_up",
                                 "ms": round(warm_ms, 1)})
            if self.sm.state == S.DISCONNECTED:
                self.connected()
            if takeoff is not None:
                takeoff()
            self.sm.to(S.AWAITING_TARGET, "waiting for a target box")
            source.start()
            if self.config.control.schedule == "fixed_rate":
                self._control_thread = threading.Thread(
                    target=self.control.run_fixed_rate, name="control", daemon=True,
                    args=(self._stop, self._new_obs, self._after_tick, self._control_failed))
                self._control_thread.start()
            while not self._stop.is_set():
                frame = source.mailbox.get(timeout_s=0.1)
                if frame is None:
                    if source.mailbox.closed:
                        log.info("video source ended")
                        self.end_reason = self.end_reason or "video source ended"
                        break
                    if self.config.control.schedule == "per_frame":
                        self.control_tick()  # no frames: stall handling still runs
                    self._flush_pending()
                else:
                    self.process_frame(self.picker.pick(frame, source.mailbox, self.tracking.locked))
                t0 = self.follow_started_mission_s
                if duration_s is not None and t0 is not None and self.clock() - t0 >= duration_s:
                    log.info("mission time %.1f s reached", duration_s)
                    self.end_reason = self.end_reason or f"mission time {duration_s:g} s reached"
                    break
            if self._error is not None:
                if isinstance(self._error, (FlightLinkError, ValueError)):
                    raise self._error
                raise PipelineError(f"control loop failed: {self._error}") from self._error
            self._stop.set()
            self._new_obs.set()
            if self._control_thread is not None:
                self._control_thread.join(timeout=5.0)
            if end_action is not None:
                self.end_action(end_action)
        except BaseException as exc:
            # one safe stop for every way of ending: signals, Ctrl-C, exceptions (a second signal is deferred)
            with deferred_signals():
                self._stop.set()  # the control thread ends its loop; the link drops what it sends meanwhile
                self._new_obs.set()
                if isinstance(exc, (StopSignal, KeyboardInterrupt)):
                    name = exc.name if isinstance(exc, StopSignal) else "SIGINT"
                    self.end_reason = f"signal {name}"
                    log.warning("%s received: safe stop", name)
                    self.flog.write({"type": "event", "t_s": self.clock(), "event": "signal", "signal": name})
                    self.engagement.safe_stop(f"{name}: safe stop")
                else:
                    stop_under_way()
                    self._error = self._error or exc
                    self.end_reason = f"error: {type(exc).__name__}: {exc}"
                    log.error("run ended by %s: %s; safe stop", type(exc).__name__, exc)
                    self.flog.write({"type": "event", "t_s": self.clock(), "event": "error",
                                     "error": f"{type(exc).__name__}: {exc}"})
                    self.engagement.safe_stop(f"error: {type(exc).__name__}: {exc}")
            raise
        finally:
            with deferred_signals():
                self._stop.set()
                self._new_obs.set()
                if self._control_thread is not None:
                    self._control_thread.join(timeout=5.0)
                if self.source is not None:
                    self.source.stop()
                self.reacquire.close()
                try:
                    self._flush_pending(final=True)
                    self.finish(started_wall)
                except Exception:
                    log.exception("writing the run's records failed")
        return self.summary

    def end_action(self, action: str) -> None:
        """What the mission does at the end: hold, land, rtl or none."""
        self.engagement.end_action(action)

    def finish(self, started_wall: float) -> dict:
        """Write the end record, the plots and summary.json; returns the summary."""
        stats = self.link.stats()
        ingest = self.source.stats() if self.source is not None else {}
        now_wall = time.monotonic()
        follow_wall_s = self.engagement.follow_started_wall_s
        end = {
            "type": "end",
            "t_s": self.clock(),
            "final_state": self.sm.state.value,
            "link_stats": stats,
            "ingest_stats": ingest,
            "frames_skipped_stale": self.frames_skipped_stale,
            "setpoint_hz": setpoint_rate_hz(self.link.send_times(), follow_wall_s),
            "setpoint_timing": setpoint_timing(self.link.send_times(), follow_wall_s,
                                               float(stats.get("setpoint_rate_hz") or self.config.link.setpoint_rate_hz)),
            "speedup": self.time_scale,
            "wall_s": now_wall - started_wall,
            "follow_wall_s": None if follow_wall_s is None else now_wall - follow_wall_s,
            "max_abs_command": self.control.max_abs_cmd,
            "gimbal": None if self.control.gimbal is None else self.control.gimbal.summary(),
            "reacquire": self.reacquire.summary(),
            "reason": self.end_reason or "stopped",
            "error": None if self._error is None else f"{type(self._error).__name__}: {self._error}",
        }
        if self.extra_summary is not None:
            end.update(self.extra_summary())
        self.summary = self.records.finish(end, self.control.max_abs_cmd)
        return self.summary

    def write_summary(self) -> Path:
        """(Re)write DIR/summary.json from self.summary."""
        return self.records.write_summary(self.summary)

    def stop(self, reason: str = "operator quit") -> None:
        self.end_reason = self.end_reason or reason
        self._stop.set()
