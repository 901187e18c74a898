"""The control loop and the video-stall monitor (app/pipeline/control.py): controller steps on the newest
observation, hover then hold on a stall, the lost action, link events first."""
from __future__ import annotations

import dataclasses
import logging
import threading
import time
from pathlib import Path

import numpy as np
import pytest

from app.config import validate_dict
from app.ingest import Frame
from app.pipeline import control as control_mod
from app.pipeline.bookkeeping import LatencyBook
from app.pipeline.control import (
    STALL_HOLD,
    STALL_HOVER,
    STALL_HOVER_START,
    STALL_NONE,
    STALL_RESUMED,
    ControlLoop,
    StallMonitor,
)
from app.pipeline.link_events import LinkEventMonitor
from app.pipeline.ports import MissionClock
from app.pipeline.tracking import TrackingLoop
from app.recording import FlightLog, read_log
from app.state import AppState, StateMachine
from flight.control.types import ZERO_CMD
from tests.app.test_app_pipeline import BoxTracker, FakeLink

S = AppState


def test_stall_monitor_hovers_then_holds_and_says_when_video_resumes() -> None:
    stall = StallMonitor(hover_s=0.5, hold_s=2.0, time_scale=1.0)
    assert stall.check(10.0, 1.0) == STALL_NONE  # no frame yet: nothing to measure against
    stall.frame_arrived(0.0)
    script = [  # (source idle wall s, now mission s) -> verdict
        ((0.1, 0.1), STALL_NONE),
        ((0.6, 0.6), STALL_HOVER_START),
        ((0.9, 0.9), STALL_HOVER),
        ((0.1, 1.0), STALL_RESUMED),  # idle again short: frames flow
        ((0.2, 1.1), STALL_NONE),
        ((2.5, 2.5), STALL_HOLD),
        ((None, 3.0), STALL_NONE),  # a source without an idle measure never stalls
    ]
    for (idle, now), verdict in script:
        assert stall.check(idle, now) == verdict, (idle, now)


def test_stall_age_is_the_shorter_of_source_idle_and_time_since_the_last_frame() -> None:
    stall = StallMonitor(hover_s=0.5, hold_s=2.0, time_scale=2.0)
    stall.frame_arrived(10.0)
    assert stall.check(0.4, 10.9) == STALL_HOVER_START and stall.age_s == pytest.approx(0.8)  # 0.4 wall x 2
    stall.engaged(11.0)  # engaging took time: no stall, hovering forgotten
    assert stall.check(0.4, 11.3) == STALL_NONE and stall.age_s == pytest.approx(0.3)


class _Rig:
    """A control loop on a fake link, a real state machine and a real tracking loop."""

    def __init__(self, tmp_path: Path, idle_s: float | None = 0.0) -> None:
        self.config = validate_dict({"station": "unit", "camera": {"width_px": 160, "height_px": 120},
                                     "control": {"schedule": "per_frame"},
                                     "recording": {"video": False, "plots": False}})
        self.link = FakeLink()
        self.clock = MissionClock(1.0)
        self.sm = StateMachine(self.clock.now)
        lock = threading.RLock()
        self.tracking = TrackingLoop(BoxTracker(), self.config.target, 4.0, (160, 120), lock)
        self.book = LatencyBook()
        self.flog = FlightLog(tmp_path / "log.jsonl")
        self.left: list[tuple] = []
        self.idle_s = idle_s
        self.loop = ControlLoop(
            control=self.config.control, follow_config=self.config.follow_config(), camera=self.config.camera.model(),
            link=self.link, clock=self.clock, sm=self.sm, lock=lock, tracking=self.tracking,
            monitor=LinkEventMonitor(self.link, self.sm), book=self.book, flog=self.flog,
            leave=lambda state, reason, action="hold": self.left.append((state, reason, action)),
            source_idle_s=lambda: self.idle_s)

    def follow(self) -> None:
        frame = Frame(np.zeros((120, 160, 3), np.uint8), 0, self.clock.now(), 0.0)
        obs = self.tracking.initialize(frame, (70.0, 50.0, 20.0, 20.0))
        self.tracking.adopt(obs)
        for state in (S.CONNECTED, S.AWAITING_TARGET, S.TRACKING):
            self.sm.to(state, "test")
        now = self.clock.now()
        self.loop.engage(obs, now)
        self.loop.engaged(obs, now)
        self.loop.stall.frame_arrived(now)
        self.sm.to(S.FOLLOWING, "test")


def test_nothing_is_commanded_unless_following(tmp_path: Path) -> None:
    rig = _Rig(tmp_path)
    rig.loop.tick()
    assert rig.link.sent == [] and rig.loop.commands_sent == 0


def test_a_step_on_the_newest_observation_sends_its_command_and_hands_it_off(tmp_path: Path) -> None:
    rig = _Rig(tmp_path)
    rig.follow()
    frame = Frame(np.zeros((120, 160, 3), np.uint8), 1, rig.clock.now(), 0.03)
    rig.tracking.track(frame)  # BoxTracker: right of centre
    rig.book.add({"type": "frame", "t_s": frame.capture_time_s}, frame.capture_time_s, 0.0, tracked=True)
    rig.loop.tick()
    assert rig.loop.commands_sent == 1 and rig.link.sent[-1] == rig.loop.last_cmd
    assert rig.loop.last_cmd.yawspeed_deg_s > 0  # turns towards the box right of centre
    assert rig.loop.max_abs_cmd["yawspeed_deg_s"] == pytest.approx(abs(rig.loop.last_cmd.yawspeed_deg_s))
    assert rig.loop.phase is not None
    transmitted = time.monotonic() + 0.005  # the link's sender thread puts the queued setpoint on the wire
    out = rig.book.release([transmitted], transmitted + 0.001, following=True)
    assert out[0]["latency_ms"] == pytest.approx(transmitted * 1000.0)  # capture_wall_s 0 in this rig


def test_a_video_stall_hovers_with_zero_velocity_then_leaves_for_holding(tmp_path: Path) -> None:
    rig = _Rig(tmp_path)
    rig.follow()
    rig.loop.stall.frame_arrived(rig.clock.now() - 1.0)
    rig.idle_s = 1.0  # past video_stall_hover_s (default 0.5 s), short of the hold
    rig.loop.tick()
    rig.loop.tick()
    assert rig.link.sent[-2:] == [ZERO_CMD, ZERO_CMD] and rig.left == []
    rig.loop.stall.frame_arrived(rig.clock.now() - 10.0)
    rig.idle_s = 10.0
    rig.loop.tick()
    assert rig.left and rig.left[0][0] == S.HOLDING and "video stalled" in rig.left[0][1]
    rig.flog.close()
    events = [r["event"] for r in read_log(rig.flog.path) if r.get("type") == "event"]
    assert events == ["video_stall_hover", "video_stall_hold"]  # the hover is logged once


class _Clocked:
    """A following rig on a hand-driven mission clock: frame() tracks a frame 0.05 s later and ticks."""

    def __init__(self, tmp_path: Path) -> None:
        self.rig = _Rig(tmp_path)
        self.t = self.rig.clock.now()
        self.rig.clock.now = lambda: self.t  # type: ignore[method-assign]
        self.rig.follow()
        self.limits = self.rig.config.follow_config().limits
        self.index = 0

    def frame(self) -> None:
        self.t += 0.05
        self.index += 1
        self.rig.tracking.track(Frame(np.zeros((120, 160, 3), np.uint8), self.index, self.t, 0.0))
        self.rig.loop.stall.frame_arrived(self.t)
        self.rig.idle_s = 0.0
        self.rig.loop.tick()

    def turning_hard(self) -> None:
        for _ in range(39):
            self.frame()
        assert abs(self.rig.link.sent[-1].yawspeed_deg_s) > 20.0  # towards the box right of centre

    def first_step_ramps_from_zero(self) -> None:
        self.frame()
        cmd = self.rig.link.sent[-1]
        assert 0.0 < abs(cmd.yawspeed_deg_s) <= self.limits.max_yaw_accel_deg_s2 * 0.05 + 1e-6, cmd


def test_following_on_after_a_stall_hover_ramps_up_from_zero_instead_of_jumping_back(tmp_path: Path) -> None:
    # a CI run's orbit flew 0 -> (1.0, -3.0) m/s in 0.04 s after a 0.31 s stall: the slew limiter went on from the
    # command before the hover, not from the zero the vehicle was told during it
    c = _Clocked(tmp_path)
    c.turning_hard()
    c.t += 0.6
    c.rig.idle_s = 0.6  # past video_stall_hover_s
    c.rig.loop.tick()
    assert c.rig.link.sent[-1] == ZERO_CMD
    c.first_step_ramps_from_zero()  # frames flow again


def test_following_again_after_a_hold_ramps_up_from_zero(tmp_path: Path) -> None:
    c = _Clocked(tmp_path)
    c.turning_hard()
    rig = c.rig
    rig.sm.to(S.HOLDING, "operator hold")  # the link's safe stop told the vehicle zero, then hold
    c.t += 5.0
    rig.sm.to(S.TRACKING, "test")
    rig.loop.engage(rig.tracking.obs, c.t)
    rig.loop.engaged(rig.tracking.obs, c.t)
    rig.sm.to(S.FOLLOWING, "test")
    c.first_step_ramps_from_zero()


def test_the_controllers_lost_action_stops_and_leaves_with_that_action(tmp_path: Path, monkeypatch) -> None:
    rig = _Rig(tmp_path)
    rig.follow()
    real_step = control_mod.ctl.step

    def step_requesting_rtl(*args, **kwargs):
        state, cmd, _status = real_step(*args, **kwargs)
        return state, cmd, control_mod.ctl.ControlStatus("LOST_ACTION", "lost", requested_action="rtl")

    monkeypatch.setattr(control_mod.ctl, "step", step_requesting_rtl)
    rig.loop.tick()
    assert rig.link.sent[-1] == ZERO_CMD
    assert rig.left == [(S.HOLDING, pytest.approx(rig.left[0][1]), "rtl")] and "rtl" in rig.left[0][1]


def test_link_events_come_before_the_controller(tmp_path: Path) -> None:
    rig = _Rig(tmp_path)
    rig.follow()
    rig.link.events.pilot_takeover.set()
    rig.loop.tick()
    assert rig.sm.state == S.DISENGAGED and rig.link.sent == []


def test_the_fixed_rate_loop_ticks_until_stopped_and_reports_a_failure(tmp_path: Path) -> None:
    rig = _Rig(tmp_path)
    stop, new_obs = threading.Event(), threading.Event()
    ticks: list[int] = []
    errors: list[Exception] = []

    def after_tick() -> None:
        ticks.append(1)
        if len(ticks) == 3:
            raise RuntimeError("boom")

    thread = threading.Thread(target=rig.loop.run_fixed_rate, args=(stop, new_obs, after_tick, errors.append))
    thread.start()
    thread.join(timeout=5.0)
    assert not thread.is_alive() and len(ticks) == 3 and isinstance(errors[0], RuntimeError)


def test_the_target_outrunning_the_vehicle_is_said_once_per_episode(tmp_path: Path, monkeypatch, caplog) -> None:
    # issue 27: the controller's ControlStatus.outrun stays True for an episode; the loop logs one event and one
    # terminal warning at its start, one event at its end, and counts the episodes (summary.json, web status)
    rig = _Rig(tmp_path)
    rig.follow()
    real_step = control_mod.ctl.step
    script = iter([False, True, True, True, False, False, True, True])

    def step_outrun(*args, **kwargs):
        state, cmd, status = real_step(*args, **kwargs)
        return state, cmd, dataclasses.replace(status, outrun=next(script))

    monkeypatch.setattr(control_mod.ctl, "step", step_outrun)
    texts = []
    with caplog.at_level(logging.WARNING, logger="app.pipeline.control"):
        for _ in range(8):
            rig.loop.tick()
            texts.append(rig.loop.outrun_text())
    rig.flog.close()
    events = [r["event"] for r in read_log(rig.flog.path) if r.get("type") == "event"]
    assert events == ["target_outruns_vehicle", "target_outrun_ended", "target_outruns_vehicle"]
    assert rig.loop.outrun_episodes == 2 and rig.loop.outrun
    assert [bool(t) for t in texts] == [False, True, True, True, False, False, True, True]
    assert sum("target outruns the vehicle" in r.getMessage() for r in caplog.records) == 2
    rig.loop.engaged(rig.tracking.obs, rig.clock.now())  # a new engage: the episode from before is over
    assert not rig.loop.outrun and rig.loop.outrun_episodes == 2


def test_the_control_loop_reports_the_controllers_estimates(tmp_path: Path) -> None:
    rig = _Rig(tmp_path)
    assert rig.loop.estimates() == {"range_est_m": None, "target_vel_ne_m_s": None, "target_speed_m_s": None,
                                    "forward_ff_m_s": None, "forward_catch_up_m_s": None}
    c = _Clocked(tmp_path / "c")
    for _ in range(5):
        c.frame()
    est = c.rig.loop.estimates()
    assert est["range_est_m"] is not None and est["range_est_m"] > 0  # box_height: on the lock-on scale
    assert est["target_vel_ne_m_s"] is not None and len(est["target_vel_ne_m_s"]) == 2
    assert est["forward_ff_m_s"] is not None
