"""The live pipeline: frames -> tracker -> follow controller -> flight link, with the state machine, recording
and the operator-control seam (app.operator.OperatorControl) that ground stations use.

Threads: the source (ingest or synthetic world) fills a latest-frame mailbox; `run()`'s thread tracks each
newest frame; a control thread steps the controller at `control.rate_hz` on the newest observation (or once per
tracked frame with `control.schedule: per_frame`); the link streams setpoints on its own thread. All times the
controller sees are on the mission clock: (wall monotonic - start) x time_scale (the simulator's speed-up; 1 on
a real vehicle). Any exception anywhere ends in the link's safe stop (zero velocity, then hold).
"""
from __future__ import annotations

import bisect
import dataclasses
import json
import logging
import math
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from app.config import StationConfig, parse_box
from app.errors import OperatorRefused, PipelineError
from app.ingest import Frame, FrameSource
from app.operator import OperatorStatus
from app.recording import FlightLog, VideoRecorder, annotate, plot_log, read_log
from app.state import AppState, StateMachine, Transition
from app.stopping import StopSignal, deferred_signals, stop_under_way
from app.summary import summarize
from flight.types import (
    ZERO_CMD,
    CameraModel,
    FlightLinkError,
    Observation,
    VehicleState,
    VelocityBodyCmd,
)
from tracker.types import BoxXYWH, TrackResult

log = logging.getLogger(__name__)

S = AppState




class OracleTracker:
    """Ground truth as a tracker (synthetic world only): for tests about the pipeline rather than the network."""

    name = "oracle"

    def __init__(self) -> None:
        self._truth: list[float] | None = None
        self._index = 0

    def observe_truth(self, truth: dict | None) -> None:
        self._truth = None if truth is None else truth.get("box")

    def initialize(self, frame_bgr: np.ndarray, box_xywh: Any) -> None:
        self._index = 0

    def track(self, frame_bgr: np.ndarray, timestamp_s: float | None = None) -> TrackResult:
        self._index += 1
        if self._truth is None:
            return TrackResult(None, 0.0, self._index, timestamp_s, ok=True, reason="target not visible")
        return TrackResult(BoxXYWH(*self._truth), 1.0, self._index, timestamp_s)


def build_tracker(section: Any) -> Any:
    """The tracker named by an app.config.TrackerSection (raises with a clear message if weights are missing)."""
    if section.name == "oracle":
        return OracleTracker()
    if section.name == "sgdvit":
        from tracker.inference import SGDViTTracker

        kwargs: dict[str, Any] = {"device": section.device, "precision": section.precision,
                                  **section.postprocess}
        if section.checkpoint:
            kwargs["checkpoint"] = section.checkpoint
        return SGDViTTracker(**kwargs)
    from tracker.baselines import make_tracker

    if section.name == "nano":
        return make_tracker("nano", model_dir=nano_model_dir(section.nano_model_dir))
    return make_tracker(section.name)


def nano_model_dir(configured: str | None = None) -> str | None:
    """The NanoTrack model folder: configured, else $FOLLOWME_NANO_MODEL, else ../shared/models/nanotrack_v2."""
    import os

    if configured:
        return configured
    if os.environ.get("FOLLOWME_NANO_MODEL"):
        return os.environ["FOLLOWME_NANO_MODEL"]
    beside = Path(__file__).resolve().parents[2] / "shared" / "models" / "nanotrack_v2"
    return str(beside) if beside.is_dir() else None


@dataclass
class _Pending:
    """A frame record waiting for the setpoint-sent time of the first command computed from it."""

    record: dict
    capture_wall_s: float
    handoff_wall_s: float | None = None


class Pipeline:
    """One run of the application. Implements app.operator.OperatorControl (thread-safe)."""

    def __init__(
        self,
        config: StationConfig,
        *,
        link: Any,
        source: FrameSource,
        tracker: Any,
        out_dir: Path,
        time_scale: float = 1.0,
        follow_config: Any | None = None,
        auto_box_from_truth: bool = False,
        on_tick: Callable[[Pipeline], None] | None = None,
        extra_summary: Callable[[], dict] | None = None,
    ) -> None:
        from flight import controller as ctl

        self._ctl = ctl
        self.config = config
        self.link = link
        self.source = source
        self.tracker = tracker
        self.out_dir = Path(out_dir)
        self.time_scale = float(time_scale)
        self.follow_config = follow_config if follow_config is not None else config.follow_config()
        self.camera: CameraModel = config.camera.model()
        self.auto_box_from_truth = auto_box_from_truth
        self.on_tick = on_tick
        self.extra_summary = extra_summary
        self._t0_wall = time.monotonic()
        self.sm = StateMachine(self.clock)
        self._lock = threading.RLock()  # control state, operator calls
        self._op_lock = threading.Lock()  # start_follow serialisation
        self._stop = threading.Event()
        self._new_obs = threading.Event()
        self._listeners: list[Callable[[OperatorStatus], None]] = []
        self._ctl_state = ctl.initial_state(self.follow_config)
        self._last_cmd: VelocityBodyCmd = ZERO_CMD
        self._last_status: Any = None
        self._obs: Observation | None = None
        self._obs_used: Observation | None = None
        self._last_frame_mission_s: float | None = None
        self._pending_select: tuple[float, float, float, float] | None = None
        self._select_error: str = ""
        self._locked = False
        self._auto_follow_done = False
        self._latest_annotated: np.ndarray | None = None
        self._latest_result: TrackResult | None = None
        self._frame_size = (self.camera.width_px, self.camera.height_px)
        self._pending: list[_Pending] = []
        self._pending_by_obs: dict[float, _Pending] = {}
        self._early_handoff: dict[float, float] = {}
        self._fps_times: list[float] = []
        self._latencies_ms: list[float] = []
        self._stall_phase = ""
        self._link_lost_handled = False
        self._takeover_handled = False
        self._desired_range_m: float | None = None
        self._error: BaseException | None = None
        self.end_reason = ""  # why the run ended (source ended, mission time, operator quit, signal, error)
        self.frames_processed = 0
        self.frames_skipped_stale = 0  # newest frames passed over for a fresher one (source.max_frame_age_ms)
        self._frame_interval_s: float | None = None  # stream frame interval, mission seconds (estimated)
        self._prev_frame: tuple[int, float] | None = None  # (index, capture time) of the last frame taken
        self.commands_sent = 0
        self.max_abs_cmd = {"forward_m_s": 0.0, "right_m_s": 0.0, "down_m_s": 0.0, "yawspeed_deg_s": 0.0}
        self.follow_started_wall_s: float | None = None
        self.follow_started_mission_s: float | None = None
        self.out_dir.mkdir(parents=True, exist_ok=True)
        (self.out_dir / "config.yaml").write_text(config.to_yaml(), encoding="utf-8")
        self.flog = FlightLog(self.out_dir / "log.jsonl")
        self.video = VideoRecorder(self.out_dir / "video.mp4", config.recording.video_fps) if config.recording.video else None
        self.sm.add_listener(self._on_transition)
        self._control_thread: threading.Thread | None = None
        self.summary: dict = {}

    # --- clocks ---------------------------------------------------------------------------------------------
    def clock(self) -> float:
        """Mission clock (s): wall monotonic since start times the simulator speed-up."""
        return (time.monotonic() - self._t0_wall) * self.time_scale

    def to_wall(self, mission_s: float) -> float:
        return self._t0_wall + mission_s / self.time_scale

    def to_mission(self, wall_s: float) -> float:
        return (wall_s - self._t0_wall) * self.time_scale

    def _vehicle(self) -> VehicleState:
        st = self.link.state()
        return dataclasses.replace(st, time_s=self.to_mission(st.time_s))

    # --- logging --------------------------------------------------------------------------------------------
    def _on_transition(self, tr: Transition) -> None:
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
        values = tuple(float(v) for v in box_norm)
        if len(values) != 4 or not all(math.isfinite(v) for v in values):
            raise OperatorRefused(f"select_target: box {box_norm!r} must be 4 finite numbers x, y, w, h (0..1)")
        x, y, w, h = values
        if w <= 0 or h <= 0:
            raise OperatorRefused(f"select_target: box {box_norm!r} is empty (w and h must be > 0)")
        if x < 0 or y < 0 or x + w > 1.0 + 1e-6 or y + h > 1.0 + 1e-6:
            raise OperatorRefused(f"select_target: box {box_norm!r} is outside the frame (x, y, x+w, y+h in 0..1)")
        min_px = self.config.tracker.min_box_px
        if w * self._frame_size[0] < min_px or h * self._frame_size[1] < min_px:
            raise OperatorRefused(f"select_target: box {box_norm!r} is smaller than {min_px} px")
        if self.sm.state == S.DISCONNECTED:
            raise OperatorRefused("select_target: not connected to the vehicle yet")
        with self._lock:
            self._pending_select = values  # applied by the tracking thread on the newest frame

    def start_follow(self, reason: str = "operator start") -> None:
        with self._op_lock:  # one engage / stop at a time; the control lock is not held while the link engages
            with self._lock:
                state = self.sm.state
                if state in (S.FOLLOWING, S.LOST):
                    return
                if not self._locked:
                    raise OperatorRefused(f"start_follow: no target locked (state {state.value}); select one first")
                if self.link.events.link_lost.is_set():
                    raise FlightLinkError("start_follow: the link to the vehicle is lost")
                obs = self._obs
                if obs is None or not obs.valid:
                    raise OperatorRefused(
                        f"start_follow: the tracker has no valid box of the target now (state {state.value})")
                # a dry run first: a box or vehicle state the controller refuses must not engage the autopilot
                self._ctl.engage(self._ctl_state, obs, self._vehicle(), self.clock(), self.follow_config)
            try:
                self.link.start_follow()  # tracking goes on meanwhile (PX4: setpoint priming, then OFFBOARD)
            except FlightLinkError as exc:
                self.flog.write({"type": "event", "t_s": self.clock(), "event": "start_follow_refused",
                                 "error": str(exc)})
                log.error("follow refused: %s", exc)
                raise
            with self._lock:
                newest = self._obs if self._obs is not None and self._obs.valid else obs
                now = self.clock()
                try:
                    self._ctl_state = self._ctl.engage(self._ctl_state, newest, self._vehicle(), now,
                                                       self.follow_config)
                except ValueError:
                    self._safe_stop_quiet()
                    raise
                self._obs_used = newest
                if self._last_frame_mission_s is not None:  # engaging took time; that is no video stall
                    self._last_frame_mission_s = max(self._last_frame_mission_s, now)
                self._takeover_handled = False
                self._link_lost_handled = False
                self._stall_phase = ""
                self.follow_started_wall_s = self.follow_started_wall_s or time.monotonic()
                if self.follow_started_mission_s is None:
                    self.follow_started_mission_s = now
                self.sm.to(S.FOLLOWING, reason)

    def _auto_follow(self) -> None:
        try:
            self.start_follow("auto-follow after lock-on")
        except Exception as exc:  # noqa: BLE001 - ends the run, which re-raises it after the safe stop
            self._error = exc
            self._stop.set()

    def stop_follow(self) -> None:
        self._leave(S.HOLDING, "operator stop")

    def clear_target(self) -> None:
        with self._lock:
            self._leave(S.HOLDING, "target cleared")
            self._locked = False
            self._obs = None
            self._latest_result = None  # the panel shows no box and no score of the old target
            self._pending_select = None
            if self.sm.state not in (S.DISCONNECTED, S.AWAITING_TARGET, S.DISENGAGED):
                self.sm.to(S.AWAITING_TARGET, "target cleared")

    def abort(self) -> None:
        with self._lock:
            log.warning("operator abort: safe stop")
            try:
                self.link.send(ZERO_CMD)
                self._last_cmd = ZERO_CMD
                self.link.stop_follow()
            except FlightLinkError as exc:
                log.error("abort: %s", exc)
            if self.sm.state in (S.FOLLOWING, S.LOST, S.TRACKING, S.AWAITING_TARGET, S.CONNECTED):
                self.sm.to(S.HOLDING, "operator abort (safe stop)")

    def status(self) -> OperatorStatus:
        st = self.link.state() if self.link is not None else None
        res = self._latest_result
        w, h = self._frame_size
        box_norm = None
        if res is not None and res.box is not None and self._locked:
            b = res.box
            box_norm = (b.x / w, b.y / h, b.w / w, b.h / h)
        stats = self.link.stats() if self.link is not None else {}
        return OperatorStatus(
            state=self.sm.state.value,
            reason=self.sm.reason,
            box_norm=box_norm,
            score=None if res is None else float(res.score),
            flight_mode=st.flight_mode if st else "UNKNOWN",
            armed=bool(st.armed) if st else False,
            relative_alt_m=None if st is None or not math.isfinite(st.relative_alt_m) else st.relative_alt_m,
            battery_remaining_frac=(None if st is None or not math.isfinite(st.battery_remaining_frac)
                                    else st.battery_remaining_frac),
            link_ok=not self.link.events.link_lost.is_set() if self.link is not None else False,
            setpoint_hz=float(stats.get("rate_hz") or 0.0),
            fps=self._fps(),
            latency_ms=self._latencies_ms[-1] if self._latencies_ms else None,
            frame_width_px=w,
            frame_height_px=h,
        )

    def latest_annotated_frame(self) -> np.ndarray | None:
        return self._latest_annotated

    def add_status_listener(self, callback: Callable[[OperatorStatus], None]) -> None:
        self._listeners.append(callback)

    # --- follow/hold helpers --------------------------------------------------------------------------------
    def _command_link(self, action: str) -> None:
        """Hold through the link's safe stop (zero velocity, then hold); other actions as the autopilot's mode."""
        if action == "hold":
            self.link.stop_follow()
        else:
            self.link.request_action(action)

    def _leave(self, new_state: AppState, reason: str, action: str = "hold") -> None:
        with self._lock:
            state = self.sm.state
            try:
                self._command_link(action)
            except FlightLinkError as exc:
                log.error("%s: %s failed: %s", reason, action, exc)
                self.flog.write({"type": "event", "t_s": self.clock(), "event": f"{action}_failed", "error": str(exc)})
            if state in (S.FOLLOWING, S.LOST) or (state == S.TRACKING and new_state != S.TRACKING):
                self.sm.to(new_state, reason)

    def command_in_force(self) -> dict[str, float] | None:
        """The command the vehicle is flying now: the last one sent while following; None when nothing is
        commanded (not following, HOLDING, DISENGAGED, after abort or link loss)."""
        if self.sm.state not in (S.FOLLOWING, S.LOST) or not self.link.following:
            return None
        cmd = self._last_cmd
        return {"forward_m_s": cmd.forward_m_s, "right_m_s": cmd.right_m_s, "down_m_s": cmd.down_m_s,
                "yawspeed_deg_s": cmd.yawspeed_deg_s}

    def _fps(self) -> float:
        times = self._fps_times[-30:]
        if len(times) < 2 or times[-1] <= times[0]:
            return 0.0
        return (len(times) - 1) / (times[-1] - times[0])

    # --- control --------------------------------------------------------------------------------------------
    def control_tick(self) -> None:
        """One controller step on the newest observation; also handles link events and video stalls."""
        with self._lock:
            now = self.clock()
            state = self.sm.state
            events = self.link.events
            if events.pilot_takeover.is_set() and not self._takeover_handled and state in (S.FOLLOWING, S.LOST):
                self._takeover_handled = True
                mode = self.link.stats().get("takeover_mode")
                self.sm.to(S.DISENGAGED, f"pilot takeover (mode {mode}); follow will not re-engage by itself")
                return
            if state not in (S.FOLLOWING, S.LOST):
                return
            if events.link_lost.is_set():
                if not self._link_lost_handled:
                    self._link_lost_handled = True
                    self.sm.to(S.HOLDING, "link lost: stopped commanding; resume only by operator start")
                    threading.Thread(target=self._safe_stop_quiet, name="link-lost-stop", daemon=True).start()
                return
            # video stall (the source offers no frames): hover, then hold. A slow tracker is not a stall: the
            # controller's own max_obs_age_s handles observations that come too late.
            idle_wall = self.source.mailbox.source_idle_s() if self.source is not None else None
            if idle_wall is not None and self._last_frame_mission_s is not None:
                age = min(idle_wall * self.time_scale, now - self._last_frame_mission_s)
                if age > self.config.control.video_stall_hold_s:
                    self.flog.write({"type": "event", "t_s": now, "event": "video_stall_hold", "age_s": age})
                    self._leave(S.HOLDING, f"video stalled for {age:.1f} s: holding")
                    return
                if age > self.config.control.video_stall_hover_s:
                    if self._stall_phase != "hover":
                        self._stall_phase = "hover"
                        self.flog.write({"type": "event", "t_s": now, "event": "video_stall_hover", "age_s": age})
                        log.warning("video stalled (%.2f s): hovering", age)
                    self._send(ZERO_CMD, None)
                    return
                if self._stall_phase == "hover":
                    self._stall_phase = ""
                    self.flog.write({"type": "event", "t_s": now, "event": "video_resumed"})
            obs = self._obs if self._obs is not self._obs_used else None  # None: no new frame since last step
            self._obs_used = self._obs
            vehicle = self._vehicle()
            yaw_cap = math.nan
            if obs is not None:
                yaw_cap = self.link.history.yaw_at(self.to_wall(obs.capture_time_s))
            self._ctl_state, cmd, status = self._ctl.step(
                self._ctl_state, obs, vehicle, yaw_cap, self.camera, self.follow_config, now
            )
            self._last_status = status
            for tr in getattr(status, "transitions", ()) or ():
                self.flog.write({"type": "controller", "t_s": now, "from": str(tr[0]), "to": str(tr[1]),
                                 "reason": str(tr[2])})
            phase = str(getattr(status, "phase", "FOLLOWING"))
            action = getattr(status, "requested_action", None)
            if action:
                self._send(ZERO_CMD, None)
                self._leave(S.HOLDING, f"target lost for {self.follow_config.lost.lost_action_s:.1f} s: {action}",
                            action=action)
                return
            self._send(cmd, obs)
            if phase == "FOLLOWING" and state == S.LOST:
                self.sm.to(S.FOLLOWING, getattr(status, "reason", "") or "target re-acquired")
            elif phase != "FOLLOWING" and state == S.FOLLOWING:
                self.sm.to(S.LOST, f"{phase}: {getattr(status, 'reason', '')}")

    def _safe_stop_quiet(self) -> None:
        try:
            self.link.stop_follow()
        except FlightLinkError as exc:
            log.warning("hold after link loss: %s (the autopilot's own failsafe applies)", exc)

    def _send(self, cmd: VelocityBodyCmd, obs: Observation | None) -> None:
        self.link.send(cmd)
        self._last_cmd = cmd
        self.commands_sent += 1
        for key in self.max_abs_cmd:
            self.max_abs_cmd[key] = max(self.max_abs_cmd[key], abs(getattr(cmd, key)))
        if obs is not None:
            pend = self._pending_by_obs.get(obs.capture_time_s)
            if pend is not None and pend.handoff_wall_s is None:
                pend.handoff_wall_s = time.monotonic()
            elif pend is None:
                self._early_handoff[obs.capture_time_s] = time.monotonic()

    def _control_loop(self) -> None:
        period_wall = 1.0 / self.config.control.rate_hz / self.time_scale
        next_t = time.monotonic()
        while not self._stop.is_set():
            try:
                self.control_tick()
                if self.on_tick is not None:
                    self.on_tick(self)
            except Exception as exc:
                log.exception("control loop failed")
                self._error = exc
                self._stop.set()
                return
            next_t += period_wall
            delay = next_t - time.monotonic()
            if delay < -period_wall:
                next_t = time.monotonic()
                delay = 0
            if self.config.control.wake_on_frame:
                # a new observation is acted on at once (latency); otherwise the fixed rate keeps ticking
                if self._new_obs.wait(max(0.0, delay)):
                    self._new_obs.clear()
                    next_t = time.monotonic()
            else:
                self._stop.wait(max(0.0, delay))

    # --- tracking -------------------------------------------------------------------------------------------
    def _lock_on(self, frame: Frame, box_px: tuple[float, float, float, float], why: str) -> None:
        h, w = frame.image_bgr.shape[:2]
        x, y, bw, bh = box_px
        x0, y0 = max(0.0, x), max(0.0, y)
        x1, y1 = min(float(w), x + bw), min(float(h), y + bh)
        if x1 - x0 < self.config.tracker.min_box_px or y1 - y0 < self.config.tracker.min_box_px:
            raise ValueError(f"target box {box_px} lies (mostly) outside the {w}x{h} frame")
        self.tracker.initialize(frame.image_bgr, (x0, y0, x1 - x0, y1 - y0))
        self._latest_result = TrackResult(BoxXYWH(x0, y0, x1 - x0, y1 - y0), 1.0, frame.index, frame.capture_time_s)
        with self._lock:
            self._locked = True
            self._obs = Observation(((x0) / w, (y0) / h, (x1 - x0) / w, (y1 - y0) / h), 1.0, frame.capture_time_s)
            state = self.sm.state
            if state in (S.FOLLOWING, S.LOST):
                with self._lock:
                    self._ctl_state = self._ctl.engage(self._ctl_state, self._obs, self._vehicle(), self.clock(),
                                                       self.follow_config)
                self.flog.write({"type": "event", "t_s": self.clock(), "event": "target_changed", "box": box_px})
            else:
                self.sm.to(S.TRACKING, why)
        log.info("locked on %s (%s)", [round(v, 1) for v in box_px], why)

    def _initial_box(self, frame: Frame) -> tuple[tuple[float, float, float, float], str] | None:
        tgt = self.config.target
        if tgt.box is not None:
            if frame.stream_time_s + 1e-9 < tgt.at_time_s:
                return None
            values, normalized = parse_box(tgt.box)
            if normalized:
                h, w = frame.image_bgr.shape[:2]
                values = (values[0] * w, values[1] * h, values[2] * w, values[3] * h)
            return values, f"box from the station config / command line at {frame.stream_time_s:.2f} s"
        if self.auto_box_from_truth and frame.truth and frame.truth.get("box") is not None:
            return tuple(frame.truth["box"]), "the synthetic world's known target box"  # type: ignore[return-value]
        return None

    def process_frame(self, frame: Frame) -> None:
        """Track one frame, publish its observation, record it (and step the controller when per_frame)."""
        h, w = frame.image_bgr.shape[:2]
        self._frame_size = (w, h)
        self._last_frame_mission_s = self.clock()  # stall detection: when frames arrive, not when captured
        if hasattr(self.tracker, "observe_truth"):
            self.tracker.observe_truth(frame.truth)
        self._fps_times.append(time.monotonic())
        if len(self._fps_times) > 120:
            del self._fps_times[:60]
        track_ms = None
        result: TrackResult | None = None
        with self._lock:
            selection, self._pending_select = self._pending_select, None
        if selection is not None:
            try:
                self._lock_on(frame, (selection[0] * w, selection[1] * h, selection[2] * w, selection[3] * h),
                              "operator selection")
            except ValueError as exc:
                log.error("selection refused: %s", exc)
                self._select_error = str(exc)
        elif not self._locked and self.sm.state == S.AWAITING_TARGET and not self._auto_follow_done:
            initial = self._initial_box(frame)
            if initial is not None:
                self._lock_on(frame, initial[0], initial[1])
                if self.config.target.auto_follow:
                    self._auto_follow_done = True
                    threading.Thread(target=self._auto_follow, name="auto-follow", daemon=True).start()
        elif self._locked:
            started = time.perf_counter()
            result = self.tracker.track(frame.image_bgr, frame.capture_time_s)
            track_ms = (time.perf_counter() - started) * 1000.0
            self._latest_result = result
            if result.box is not None and result.ok:
                b = result.box
                obs = Observation((b.x / w, b.y / h, b.w / w, b.h / h), float(result.score), frame.capture_time_s,
                                  valid=True)
            else:
                obs = Observation((0.0, 0.0, 0.0, 0.0), float(result.score), frame.capture_time_s, valid=False)
            with self._lock:
                self._obs = obs
            self._new_obs.set()
        self.frames_processed += 1
        if self.config.control.schedule == "per_frame":
            # one controller step per tracked frame, before recording, so the record carries its own command
            self.control_tick()
            if self.on_tick is not None:
                self.on_tick(self)
        self._record_frame(frame, result, track_ms)
        self._flush_pending()

    def _fresher(self, frame: Frame) -> Frame:
        """`frame`, or the next one when `frame` is already stale and the next is due within one interval.

        A tracker a little slower than the camera otherwise always starts on a frame about half an interval
        old; waiting for the next capture instead trades a little throughput for fresher observations (and a
        few idle milliseconds for the other threads on a small CPU). Off for lossless (as-fast-as-possible)
        sources, before lock-on and with source.max_frame_age_ms = 0."""
        prev, self._prev_frame = self._prev_frame, (frame.index, frame.capture_time_s)
        if prev is not None and frame.index > prev[0] and frame.capture_time_s > prev[1]:
            est = (frame.capture_time_s - prev[1]) / (frame.index - prev[0])
            last = self._frame_interval_s
            self._frame_interval_s = est if last is None else 0.8 * last + 0.2 * est
        max_age_s = self.config.source.max_frame_age_ms / 1000.0 * self.time_scale  # mission seconds
        interval = self._frame_interval_s
        if max_age_s <= 0.0 or interval is None or not self._locked or self.source.mailbox.lossless:
            return frame
        age = self.clock() - frame.capture_time_s
        if age <= max_age_s or age >= interval:
            return frame
        newer = self.source.mailbox.get(timeout_s=(interval - age) / self.time_scale + 0.005)
        if newer is None:
            return frame
        self.frames_skipped_stale += 1
        self._prev_frame = (newer.index, newer.capture_time_s)
        return newer

    def _record_frame(self, frame: Frame, result: TrackResult | None, track_ms: float | None) -> None:
        h, w = frame.image_bgr.shape[:2]
        state = self.sm.state.value
        box = None
        score = None
        if self._locked and self._latest_result is not None and self._latest_result.box is not None:
            box = list(self._latest_result.box.as_tuple())
            score = float(self._latest_result.score)
        if result is not None and result.box is None:
            box = None
        command = self.command_in_force()
        st = self.link.state()
        record: dict[str, Any] = {
            "type": "frame",
            "t_s": frame.capture_time_s,
            "index": frame.index,
            "stream_time_s": frame.stream_time_s,
            "width_px": w,
            "height_px": h,
            "state": state,
            "box": box,
            "score": score,
            "track_ms": track_ms,
            "command": command,
            "phase": str(getattr(self._last_status, "phase", "")) if self._last_status is not None else None,
            "vehicle": {
                "ned_m": list(st.ned_position_m),
                "yaw_deg": st.yaw_deg,
                "alt_m": st.relative_alt_m,
                "mode": st.flight_mode,
                "armed": st.armed,
            },
        }
        if box is not None:
            record["offset_x_norm"] = (box[0] + box[2] / 2) / w - 0.5
            record["offset_y_norm"] = (box[1] + box[3] / 2) / h - 0.5
            record["box_h_norm"] = box[3] / h
        if frame.truth is not None:
            tb = frame.truth.get("box")
            record["truth_box"] = tb
            record["truth_range_m"] = frame.truth.get("range_m")
            if tb is not None:
                record["truth_offset_x_norm"] = (tb[0] + tb[2] / 2) / w - 0.5
            if state in ("FOLLOWING", "LOST"):
                if self._desired_range_m is None:
                    mode = self.follow_config.distance_mode
                    self._desired_range_m = (self.follow_config.follow_distance_m if mode == "ground_range"
                                             else frame.truth.get("range_m"))
                record["desired_range_m"] = self._desired_range_m
        if self.video is not None or self._listeners or self.config.recording.annotate_every_frame:
            image = annotate(
                frame.image_bgr, box=box, score=score, state=state, command=command, fps=self._fps(),
                latency_ms=self._latencies_ms[-1] if self._latencies_ms else None,
                truth_box=frame.truth.get("box") if frame.truth else None,
            )
            self._latest_annotated = image
            if self.video is not None:
                self.video.write(image)
        pend = _Pending(record, self.to_wall(frame.capture_time_s))
        pend.handoff_wall_s = self._early_handoff.pop(frame.capture_time_s, None)
        self._pending.append(pend)
        if result is not None and pend.handoff_wall_s is None:
            self._pending_by_obs[frame.capture_time_s] = pend
        self._early_handoff.clear()
        self._notify()

    def _flush_pending(self, final: bool = False) -> None:
        """Write frame records once the setpoint carrying their command has been sent (their latency known)."""
        if not self._pending:
            return
        send_times = self.link.send_times()
        now = time.monotonic()
        keep: list[_Pending] = []
        for pend in self._pending:
            lat = None
            if pend.handoff_wall_s is not None:
                i = bisect.bisect_left(send_times, pend.handoff_wall_s)
                if i < len(send_times):
                    lat = (send_times[i] - pend.capture_wall_s) * 1000.0
                elif not final and now - pend.handoff_wall_s < 1.0:
                    keep.append(pend)
                    continue
            elif not final and now - pend.capture_wall_s < 0.5 and self.sm.state in (S.FOLLOWING, S.LOST):
                keep.append(pend)  # its command may still come (fixed-rate controller)
                continue
            if lat is not None:
                pend.record["latency_ms"] = lat
                self._latencies_ms.append(lat)
            self.flog.write(pend.record)
            self._pending_by_obs.pop(pend.record["t_s"], None)
        self._pending = keep

    # --- the run --------------------------------------------------------------------------------------------
    def connected(self) -> None:
        self.sm.to(S.CONNECTED, f"link up ({self.link.backend_name}/{self.link.autopilot})")

    def run(self, duration_s: float | None = None, takeoff: Callable[[], None] | None = None,
            end_action: str | None = None) -> dict:
        """Run until the source ends, `duration_s` of mission time has passed while following, or stop();
        then `end_action` (hold, land, rtl, none). Returns the summary (also in self.summary / summary.json)."""
        started_wall = time.monotonic()
        try:
            if self.sm.state == S.DISCONNECTED:
                self.connected()
            if takeoff is not None:
                takeoff()
            self.sm.to(S.AWAITING_TARGET, "waiting for a target box")
            self.source.start()
            if self.config.control.schedule == "fixed_rate":
                self._control_thread = threading.Thread(target=self._control_loop, name="control", daemon=True)
                self._control_thread.start()
            while not self._stop.is_set():
                frame = self.source.mailbox.get(timeout_s=0.1)
                if frame is None:
                    if self.source.mailbox.closed:
                        log.info("video source ended")
                        self.end_reason = self.end_reason or "video source ended"
                        break
                    if self.config.control.schedule == "per_frame":
                        self.control_tick()  # no frames: stall handling still runs
                    self._flush_pending()
                else:
                    self.process_frame(self._fresher(frame))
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
                if isinstance(exc, (StopSignal, KeyboardInterrupt)):
                    name = exc.name if isinstance(exc, StopSignal) else "SIGINT"
                    self.end_reason = f"signal {name}"
                    log.warning("%s received: safe stop", name)
                    self.flog.write({"type": "event", "t_s": self.clock(), "event": "signal", "signal": name})
                    self._safe_stop(f"{name}: safe stop")
                else:
                    stop_under_way()
                    self._error = self._error or exc
                    self.end_reason = f"error: {type(exc).__name__}: {exc}"
                    log.error("run ended by %s: %s; safe stop", type(exc).__name__, exc)
                    self.flog.write({"type": "event", "t_s": self.clock(), "event": "error",
                                     "error": f"{type(exc).__name__}: {exc}"})
                    self._safe_stop(f"error: {type(exc).__name__}: {exc}")
            raise
        finally:
            with deferred_signals():
                self._stop.set()
                self._new_obs.set()
                if self._control_thread is not None:
                    self._control_thread.join(timeout=5.0)
                if self.source is not None:
                    self.source.stop()
                try:
                    self._flush_pending(final=True)
                    self.finish(started_wall)
                except Exception:
                    log.exception("writing the run's records failed")
        return self.summary

    def _safe_stop(self, reason: str) -> None:
        try:
            self.link.send(ZERO_CMD)
            self.link.stop_follow()
        except Exception as exc:  # noqa: BLE001 - the safe stop must be attempted fully and never mask the cause
            log.error("safe stop failed: %s", exc)
        if self.sm.state in (S.FOLLOWING, S.LOST, S.TRACKING, S.AWAITING_TARGET, S.CONNECTED):
            self.sm.to(S.HOLDING, reason)

    def end_action(self, action: str) -> None:
        """What the mission does at the end: hold, land, rtl or none."""
        if action == "none":
            self._safe_stop("run ended")
            return
        with self._lock:
            state = self.sm.state
            try:
                self._command_link(action)
            except FlightLinkError as exc:
                log.error("end action %s failed: %s", action, exc)
            if state in (S.FOLLOWING, S.LOST, S.TRACKING, S.AWAITING_TARGET, S.CONNECTED):
                self.sm.to(S.HOLDING, f"run ended: {action}")

    def finish(self, started_wall: float) -> dict:
        """Write the end record, the plots and summary.json; returns the summary."""
        stats = self.link.stats()
        ingest = self.source.stats()
        send_times = self.link.send_times()
        setpoint_hz = None
        if self.follow_started_wall_s is not None:
            sent = [t for t in send_times if t >= self.follow_started_wall_s]
            if len(sent) >= 2 and sent[-1] > sent[0]:
                setpoint_hz = (len(sent) - 1) / (sent[-1] - sent[0])
        end = {
            "type": "end",
            "t_s": self.clock(),
            "final_state": self.sm.state.value,
            "link_stats": stats,
            "ingest_stats": ingest,
            "frames_skipped_stale": self.frames_skipped_stale,
            "setpoint_hz": setpoint_hz,
            "speedup": self.time_scale,
            "wall_s": time.monotonic() - started_wall,
            "follow_wall_s": (None if self.follow_started_wall_s is None
                              else time.monotonic() - self.follow_started_wall_s),
            "max_abs_command": self.max_abs_cmd,
            "reason": self.end_reason or "stopped",
            "error": None if self._error is None else f"{type(self._error).__name__}: {self._error}",
        }
        if self.extra_summary is not None:
            end.update(self.extra_summary())
        self.flog.write(end)
        self.flog.close()
        if self.video is not None:
            self.video.close()
        records = read_log(self.flog.path)
        summary = summarize(records)
        summary["max_abs_command"] = self.max_abs_cmd
        summary["out_dir"] = str(self.out_dir)
        summary["log"] = str(self.flog.path)
        summary["video"] = None if self.video is None else str(self.video.path)
        if self.config.recording.plots:
            summary["plots"] = [str(p) for p in plot_log(records, self.out_dir)]
        self.summary = summary
        self.write_summary()
        return summary

    def write_summary(self) -> Path:
        """(Re)write DIR/summary.json from self.summary."""
        path = self.out_dir / "summary.json"
        path.write_text(json.dumps(self.summary, indent=2, default=str), encoding="utf-8")
        return path

    def stop(self, reason: str = "operator quit") -> None:
        self.end_reason = self.end_reason or reason
        self._stop.set()


__all__ = ["OracleTracker", "Pipeline", "PipelineError", "build_tracker"]
