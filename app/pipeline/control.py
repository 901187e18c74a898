"""The control half of the pipeline: the follow controller stepped on the newest observation (at a fixed rate or
once per tracked frame), the video-stall monitor (hover, then hold) and the lost-target action.
"""
from __future__ import annotations

import dataclasses
import logging
import math
import threading
import time
from collections.abc import Callable

from app.config import ControlSection
from app.pipeline.bookkeeping import LatencyBook
from app.pipeline.gimbal import GimbalLoop
from app.pipeline.link_events import FOLLOW_STATES, LinkEventMonitor
from app.pipeline.ports import MissionClock, PipelineLink
from app.pipeline.tracking import TrackingLoop
from app.recording import FlightLog
from app.state import AppState, StateMachine
from flight.control import controller as ctl
from flight.control.follow_config import FollowConfig
from flight.control.types import ZERO_CMD, CameraModel, Observation, VehicleState, VelocityBodyCmd

log = logging.getLogger(__name__)

# what the stall monitor says about the video at a control tick
STALL_NONE = ""
STALL_HOVER_START = "hover_start"  # stalled past video_stall_hover_s: hover (logged once)
STALL_HOVER = "hover"  # still stalled: keep hovering
STALL_HOLD = "hold"  # stalled past video_stall_hold_s: stop commanding, hold
STALL_RESUMED = "resumed"  # frames again after a hover


class StallMonitor:
    """Video stall = the source offers no frames. A slow tracker is not a stall: the controller's own
    max_obs_age_s handles observations that come too late."""

    def __init__(self, hover_s: float, hold_s: float, time_scale: float) -> None:
        self.hover_s = hover_s
        self.hold_s = hold_s
        self.time_scale = time_scale
        self.hovering = False
        self.last_frame_mission_s: float | None = None  # when a frame last arrived (not when it was captured)
        self.age_s: float | None = None  # the stall age at the last check

    def frame_arrived(self, now_s: float) -> None:
        self.last_frame_mission_s = now_s

    def engaged(self, now_s: float) -> None:
        """Follow starts: engaging took time, which is no video stall."""
        if self.last_frame_mission_s is not None:
            self.last_frame_mission_s = max(self.last_frame_mission_s, now_s)
        self.hovering = False

    def check(self, source_idle_wall_s: float | None, now_s: float) -> str:
        """One of the STALL_* verdicts; `source_idle_wall_s`: how long the source has offered nothing (wall s)."""
        self.age_s = None
        if source_idle_wall_s is None or self.last_frame_mission_s is None:
            return STALL_NONE
        age = min(source_idle_wall_s * self.time_scale, now_s - self.last_frame_mission_s)
        self.age_s = age
        if age > self.hold_s:
            return STALL_HOLD
        if age > self.hover_s:
            if self.hovering:
                return STALL_HOVER
            self.hovering = True
            return STALL_HOVER_START
        if self.hovering:
            self.hovering = False
            return STALL_RESUMED
        return STALL_NONE


class ControlLoop:
    """Controller state and the command sent; `tick()` is one step (under the pipeline's control lock)."""

    def __init__(self, *, control: ControlSection, follow_config: FollowConfig, camera: CameraModel,
                 link: PipelineLink, clock: MissionClock, sm: StateMachine, lock: threading.RLock,
                 tracking: TrackingLoop, monitor: LinkEventMonitor, book: LatencyBook, flog: FlightLog,
                 leave: Callable[..., None], source_idle_s: Callable[[], float | None],
                 gimbal: GimbalLoop | None = None) -> None:
        self.control = control
        self.gimbal = gimbal  # None: the fixed mount, always
        self.follow_config = follow_config
        self.camera = camera
        self.link = link
        self.clock = clock
        self.sm = sm
        self.lock = lock
        self.tracking = tracking
        self.monitor = monitor
        self.book = book
        self.flog = flog
        self.leave = leave  # (new_state, reason, action="hold"): the pipeline's way out of following
        self.source_idle_s = source_idle_s
        self.stall = StallMonitor(control.video_stall_hover_s, control.video_stall_hold_s, clock.time_scale)
        self.state: ctl.ControllerState = ctl.initial_state(follow_config)
        self.last_cmd: VelocityBodyCmd = ZERO_CMD
        self.last_status: ctl.ControlStatus | None = None
        self.obs_used: Observation | None = None
        self.commands_sent = 0
        self.outrun = False  # an episode of the target outrunning the vehicle is under way (ControlStatus.outrun)
        self.outrun_episodes = 0  # how many started this run (each said once: log event, terminal, status)
        self.max_abs_cmd = {"forward_m_s": 0.0, "right_m_s": 0.0, "down_m_s": 0.0, "yawspeed_deg_s": 0.0}

    def vehicle(self) -> VehicleState:
        """The link's vehicle state with its time on the mission clock."""
        st = self.link.state()
        return dataclasses.replace(st, time_s=self.clock.to_mission(st.time_s))

    def engage(self, obs: Observation, now_s: float, dry_run: bool = False) -> None:
        """Engage the controller on `obs` (ValueError when it refuses); `dry_run`: check only."""
        if self.gimbal is not None:
            self.gimbal.check_engage()
            self.gimbal.reset()
        base = self.state
        if self.sm.state not in FOLLOW_STATES:  # from a hold: the vehicle was last told zero (the link's safe stop)
            base = ctl.hovered(base, now_s)
        state = ctl.engage(base, obs, self.vehicle(), now_s, self.follow_config)
        if not dry_run:
            self.state = state

    def set_mode(self, mode: str) -> FollowConfig:
        """Follow with `mode` from the next engage on (the caller refuses it while following); raises the
        controller's ConfigError (a ValueError: key, value, allowed) for an unknown or infeasible mode."""
        self.follow_config = dataclasses.replace(self.follow_config, mode=mode)
        self.flog.write({"type": "event", "t_s": self.clock.now(), "event": "follow_mode", "mode": mode})
        return self.follow_config

    def engaged(self, obs: Observation, now_s: float) -> None:
        """Follow started on `obs`: the next step sees only newer observations; stalls and events start afresh."""
        self.obs_used = obs
        self.outrun = False  # a new engage starts afresh: an episode from before it is over
        self.stall.engaged(now_s)
        self.monitor.rearm()

    def send(self, cmd: VelocityBodyCmd, obs: Observation | None) -> None:
        self.link.send(cmd)
        self.last_cmd = cmd
        self.commands_sent += 1
        for key in self.max_abs_cmd:
            self.max_abs_cmd[key] = max(self.max_abs_cmd[key], abs(getattr(cmd, key)))
        if obs is not None:
            self.book.command_handed_off(obs.capture_time_s, time.monotonic())

    def estimates(self) -> dict[str, object]:
        """For the frame log: the controller's range estimate, the target's estimated ground velocity and the
        forward command's feed-forward and catch-up parts at the last step (None where it has none)."""
        out: dict[str, object] = dict(ctl.estimates(self.state))
        diag = self.last_status.diagnostics if self.last_status is not None else {}
        for key in ("forward_ff_m_s", "forward_catch_up_m_s"):
            out[key] = diag.get(key) if self.state.phase != ctl.IDLE else None
        return out

    def outrun_text(self) -> str:
        """One line for the operator while the target outruns the vehicle ("" otherwise)."""
        if not self.outrun:
            return ""
        est = ctl.estimates(self.state)
        speed = est["target_speed_m_s"]
        return (f"target outruns the vehicle: {est['range_est_m'] or math.nan:.0f} m away at full forward speed"
                + (f" (target {speed:.1f} m/s)" if isinstance(speed, float) else ""))

    def _note_outrun(self, status: ctl.ControlStatus, cmd: VelocityBodyCmd, now_s: float) -> None:
        """Say once per episode that the target outruns the vehicle (flight.control.outrun OUTRUN_*): an event in the
        log and a terminal warning at its start, an event at its end; `outrun` / `outrun_text()` for the status."""
        if status.outrun == self.outrun:
            return
        self.outrun = status.outrun
        est = ctl.estimates(self.state)
        if status.outrun:
            self.outrun_episodes += 1
            limit = self.follow_config.limits.max_forward_m_s
            self.flog.write({"type": "event", "t_s": now_s, "event": "target_outruns_vehicle",
                             "range_est_m": est["range_est_m"], "hold_m": self.follow_config.hold_distance_m,
                             "target_speed_m_s": est["target_speed_m_s"], "forward_m_s": cmd.forward_m_s,
                             "max_forward_m_s": limit, "episode": self.outrun_episodes})
            log.warning("%s; hold %.0f m, forward command %.1f of %.1f m/s", self.outrun_text(),
                        self.follow_config.hold_distance_m, cmd.forward_m_s, limit)
        else:
            self.flog.write({"type": "event", "t_s": now_s, "event": "target_outrun_ended",
                             "range_est_m": est["range_est_m"], "phase": str(status.phase)})
            log.info("the vehicle keeps up with the target again (%s)", status.phase)

    @property
    def phase(self) -> str | None:
        return None if self.last_status is None else str(self.last_status.phase)

    def tick(self) -> None:
        """One controller step on the newest observation; also handles link events and video stalls."""
        with self.lock:
            now = self.clock.now()
            state = self.sm.state
            if self.monitor.pilot_took_over(state) or state not in FOLLOW_STATES or self.monitor.link_down():
                return
            if self._stalled(now):
                return
            newest = self.tracking.obs
            obs = newest if newest is not self.obs_used else None  # None: no new frame since the last step
            self.obs_used = newest
            vehicle = self.vehicle()
            yaw_cap = math.nan
            if obs is not None:
                yaw_cap = self.link.history.yaw_at(self.clock.to_wall(obs.capture_time_s))
            camera = self.camera if self.gimbal is None else self.gimbal.camera_for(vehicle)
            self.state, cmd, status = ctl.step(self.state, obs, vehicle, yaw_cap, camera, self.follow_config, now)
            self.last_status = status
            self._note_outrun(status, cmd, now)
            for tr in status.transitions:
                self.flog.write({"type": "controller", "t_s": now, "from": str(tr[0]), "to": str(tr[1]),
                                 "reason": str(tr[2])})
            phase = str(status.phase)
            if status.requested_action:
                self.send(ZERO_CMD, None)
                self.leave(AppState.HOLDING, f"target lost for {self.follow_config.lost.lost_action_s:.1f} s: "
                                             f"{status.requested_action}", action=status.requested_action)
                return
            self.send(cmd, obs)
            if self.gimbal is not None:
                self.gimbal.step(obs, vehicle, now)
            if phase == "FOLLOWING" and state == AppState.LOST:
                self.sm.to(AppState.FOLLOWING, status.reason or "target re-acquired")
            elif phase != "FOLLOWING" and state == AppState.FOLLOWING:
                self.sm.to(AppState.LOST, f"{phase}: {status.reason}")

    def _stalled(self, now: float) -> bool:
        """Video stall handling; True when this tick ends here (hovering or holding)."""
        verdict = self.stall.check(self.source_idle_s(), now)
        age = self.stall.age_s
        if verdict == STALL_HOLD:
            self.flog.write({"type": "event", "t_s": now, "event": "video_stall_hold", "age_s": age})
            self.leave(AppState.HOLDING, f"video stalled for {age:.1f} s: holding")
            return True
        if verdict in (STALL_HOVER_START, STALL_HOVER):
            if verdict == STALL_HOVER_START:
                self.flog.write({"type": "event", "t_s": now, "event": "video_stall_hover", "age_s": age})
                log.warning("video stalled (%.2f s): hovering", age)
            self.send(ZERO_CMD, None)
            self.state = ctl.hovered(self.state, now)
            return True
        if verdict == STALL_RESUMED:
            self.flog.write({"type": "event", "t_s": now, "event": "video_resumed"})
        return False

    def run_fixed_rate(self, stop: threading.Event, new_obs: threading.Event, after_tick: Callable[[], None],
                       on_error: Callable[[Exception], None]) -> None:
        """The control thread: tick at control.rate_hz (mission time); with wake_on_frame a new observation is
        acted on at once (latency), otherwise the fixed rate keeps ticking."""
        period_wall = 1.0 / self.control.rate_hz / self.clock.time_scale
        next_t = time.monotonic()
        while not stop.is_set():
            try:
                self.tick()
                after_tick()
            except Exception as exc:
                log.exception("control loop failed")
                on_error(exc)
                return
            next_t += period_wall
            delay = next_t - time.monotonic()
            if delay < -period_wall:
                next_t = time.monotonic()
                delay = 0
            if self.control.wake_on_frame:
                if new_obs.wait(max(0.0, delay)):
                    new_obs.clear()
                    next_t = time.monotonic()
            else:
                stop.wait(max(0.0, delay))
