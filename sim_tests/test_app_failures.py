"""Failure scenarios of the application, each in the closed loop (synthetic world, simulated PX4, oracle
tracker so that the behaviour under test is the pipeline's, not the network's): exact states, reasons and that
no setpoint exceeds the limits."""
from __future__ import annotations

import math
import time
from pathlib import Path

import pytest

from app.run.demo import main as demo_main
from flight.control.types import CommandRejected
from sim_tests.app_scenarios import command_violations, run_scenario, setpoint_violations, station

pytestmark = pytest.mark.slow


def _limits_ok(res, overrides=None) -> None:
    config = station(overrides)
    assert not setpoint_violations(res.sim, config)
    assert not command_violations(res.records, config)


def test_occluded_3s_then_back_coasts_and_reacquires(tmp_path: Path) -> None:
    overrides = {"world": {"occlusions": [{"start_s": 6.0, "duration_s": 3.0}]}}
    res = run_scenario(tmp_path, seconds=16.0, overrides=overrides)
    assert res.error is None, res.error
    names = res.state_names()
    i_lost = names.index("LOST")
    assert names[i_lost - 1] == "FOLLOWING" and names[i_lost + 1] == "FOLLOWING"  # coast, then re-acquire
    assert "HOLDING" not in names[: len(names) - 1]  # only the end of the run holds
    lost_t = next(r["t_s"] for r in res.records if r.get("type") == "state" and r["to"] == "LOST")
    back_t = [r["t_s"] for r in res.records if r.get("type") == "state" and r["to"] == "FOLLOWING"][1]
    t0 = res.pipe.follow_started_mission_s
    assert 5.9 <= lost_t - t0 <= 7.0  # lost as soon as the target vanished (plus the controller's detection)
    assert 8.9 <= back_t - t0 <= 10.5  # back after 3 s + reacquire_frames
    frames = res.frames()
    during = [f for f in frames if t0 + 8.0 <= f["t_s"] <= t0 + 9.0]  # deep in the gap: hover (zero command)
    assert during and all(abs(f["command"]["forward_m_s"]) < 1e-6 and abs(f["command"]["yawspeed_deg_s"]) < 1e-6
                          for f in during)
    late = [f for f in frames if f["t_s"] >= t0 + 12.0]
    centred = [abs(f["truth_offset_x_norm"]) <= 0.15 for f in late if f.get("truth_offset_x_norm") is not None]
    assert centred and sum(centred) / len(centred) >= 0.9
    _limits_ok(res, overrides)


def test_target_leaves_for_good_lost_then_configured_action(tmp_path: Path) -> None:
    overrides = {"world": {"leave_at_s": 4.0},
                 "control": {"follow": {"lost": {"coast_s": 0.5, "lost_hover_s": 1.5, "lost_action_s": 4.0,
                                                 "action": "land"}}}}
    res = run_scenario(tmp_path, seconds=14.0, overrides=overrides)
    assert res.error is None, res.error
    states = res.states()
    names = [n for n, _ in states]
    assert names[-2:] == ["LOST", "HOLDING"], states
    assert "land" in states[-1][1]
    t = {r["to"]: r["t_s"] for r in res.records if r.get("type") == "state"}
    t0 = res.pipe.follow_started_mission_s
    assert 7.5 <= t["HOLDING"] - t0 <= 9.5  # left at 4 s, action after lost_action_s = 4 s
    assert res.sim.mode == "LAND"
    _limits_ok(res, overrides)


def test_video_stall_1s_hovers_then_resumes(tmp_path: Path) -> None:
    stall_at = {}

    def stall(sim_t: float) -> float:
        # the world's sim clock: stall once, 6 s after the target was released
        rel = stall_at.setdefault("t", None)
        if rel is None and res_holder.get("t0") is not None and sim_t - res_holder["t0"] >= 6.0:
            stall_at["t"] = sim_t
            return 1.0
        return 0.0

    res_holder: dict = {}

    def script(pipe, session, t, events):
        res_holder.setdefault("t0", session.sim.truth().time_s - t)

    res = run_scenario(tmp_path, seconds=12.0, script=script, stall=stall)
    assert res.error is None, res.error
    ev = [r["event"] for r in res.records if r.get("type") == "event"]
    assert "video_stall_hover" in ev and "video_resumed" in ev and "video_stall_hold" not in ev
    assert "HOLDING" not in res.state_names()[:-1]
    # during the stall the vehicle was told to hover: the setpoints it received were zero
    hover = next(r for r in res.records if r.get("event") == "video_stall_hover")
    resume_t = next(r["t_s"] for r in res.records if r.get("event") == "video_resumed")
    # the hover starts once no frame came for video_stall_hover_s (0.3 s) and ends when frames resume, within the
    # 1 s stall; how long it lasts depends on when the control thread's tick lands (a late tick on a loaded CI
    # machine left 0.12 s), so the bound is on the order and the stall, not on a minimum length
    assert hover["age_s"] >= 0.3
    assert 0.0 < resume_t - hover["t_s"] <= 1.0
    _limits_ok(res)


def test_video_stall_for_good_holds(tmp_path: Path) -> None:
    holder: dict = {}

    def script(pipe, session, t, events):
        holder.setdefault("t0", session.sim.truth().time_s - t)
        if pipe.sm.state.value == "HOLDING" and "held" not in events:
            events["held"] = t
        if "held" in events and t - events["held"] > 1.0:
            pipe.stop()

    def stall(sim_t: float) -> float:
        if holder.get("t0") is not None and sim_t - holder["t0"] >= 5.0:
            return 3600.0
        return 0.0

    res = run_scenario(tmp_path, seconds=30.0, script=script, stall=stall)
    assert res.error is None, res.error
    states = res.states()
    hold = [(n, why) for n, why in states if n == "HOLDING"]
    assert hold and "video stalled" in hold[0][1]
    ev = [r for r in res.records if r.get("type") == "event"]
    hover = next(r["t_s"] for r in ev if r["event"] == "video_stall_hover")
    held = next(r["t_s"] for r in res.records if r.get("type") == "state" and r["to"] == "HOLDING")
    assert 2.3 <= held - hover <= 4.5  # hover at 0.3 s without frames, hold at 3.0 s (margin: loaded machine)
    assert res.sim.mode == "HOLD"
    _limits_ok(res)


def test_link_drop_stops_commanding_and_resumes_only_by_operator(tmp_path: Path) -> None:
    def script(pipe, session, t, events):
        if t >= 4.0 and "dropped" not in events:
            events["dropped"] = time.monotonic()
            session.sim.drop_link(2.5)  # wall seconds
        if "dropped" in events and "back" not in events and time.monotonic() - events["dropped"] > 3.5:
            events["back"] = True
            events["state_before_operator"] = pipe.sm.state.value
            events["setpoints_before_operator"] = len(session.sim.setpoints)
            time.sleep(1.0)  # nothing re-engages by itself meanwhile
            events["state_after_wait"] = pipe.sm.state.value
            events["setpoints_after_wait"] = len(session.sim.setpoints)
            pipe.start_follow()
            events["state_after_operator"] = pipe.sm.state.value
            events["resumed_t"] = t
        if "resumed_t" in events and t - events["resumed_t"] > 3.0:
            pipe.stop()

    # a slow target, so that it is still in view when the operator resumes after the hold
    res = run_scenario(tmp_path, seconds=60.0, script=script, overrides={"world": {"target_speed_m_s": 0.5}})
    assert res.error is None, res.error
    ev = res.events
    assert not ev.get("script_errors"), ev
    states = res.states()
    hold = [why for n, why in states if n == "HOLDING"]
    assert hold and "link lost" in hold[0]
    assert ev["state_before_operator"] == "HOLDING" and ev["state_after_wait"] == "HOLDING"
    assert ev["setpoints_after_wait"] == ev["setpoints_before_operator"]  # nothing sent while holding
    assert ev["state_after_operator"] == "FOLLOWING"
    assert [n for n, _ in states].count("FOLLOWING") == 2
    _limits_ok(res)


def test_pilot_takeover_disengages_and_never_reengages(tmp_path: Path) -> None:
    def script(pipe, session, t, events):
        if t >= 4.0 and "taken" not in events:
            events["taken"] = session.sim.sim_time_s
            assert session.sim.pilot_mode_change("POSCTL")

    res = run_scenario(tmp_path, seconds=10.0, script=script)
    assert res.error is None, res.error
    names = res.state_names()
    i = names.index("DISENGAGED")
    assert "FOLLOWING" not in names[i:]
    assert res.pipe.sm.state.value == "DISENGAGED"
    assert res.sim.mode == "POSCTL"
    taken = res.events["taken"]
    # the link sees the new mode in the next HEARTBEAT (1 Hz, simulated time, as on PX4): nothing after that
    late = [sp for sp in res.sim.setpoints if sp.sim_time_s > taken + 1.5]
    assert not late, f"{len(late)} setpoints after the takeover"
    _limits_ok(res)


def test_autopilot_refusing_offboard_is_a_clear_error_and_nothing_flies(tmp_path: Path) -> None:
    def script(pipe, session, t, events):  # never reached: follow never starts
        events["followed"] = True

    # the simulated PX4 refuses OFFBOARD (its fault hook); take-off and hold need no other mode change
    res = run_scenario(tmp_path, seconds=5.0, script=script, faults=("0:refuse_mode:OFFBOARD",))
    assert isinstance(res.error, CommandRejected), res.error
    assert "DENIED" in str(res.error) or "denied" in str(res.error).lower()
    assert "followed" not in res.events
    assert "FOLLOWING" not in res.state_names()
    refused = [r for r in res.records if r.get("event") == "follow_refused"]
    assert refused and "rejected" in refused[0]["error"]
    sim = res.sim
    assert sim.mode != "OFFBOARD"
    moving = [sp for sp in sim.setpoints
              if any(abs(sp.fields.get(k) or 0.0) > 1e-6 for k in ("vx", "vy", "vz", "yaw_rate"))]
    assert not moving  # only the zero priming setpoints were sent
    truth = sim.truth()
    assert math.hypot(truth.north_m, truth.east_m) < 0.5 and abs(truth.yaw_rate_deg_s) < 1.0


def test_bad_config_is_a_clear_error_before_anything_connects(tmp_path: Path, monkeypatch, capsys) -> None:
    from flight.sim import autopilot

    started = []
    monkeypatch.setattr(autopilot.SimAutopilot, "start", lambda self: started.append(self))
    bad = tmp_path / "bad.yaml"
    bad.write_text("station: bad\nlink:\n  url: sim\n  max_yawspeed_deg_s: 900\nworld: {}\n")
    out = tmp_path / "run"
    assert demo_main(["--config", str(bad), "--out", str(out), "--tracker", "oracle"]) == 2
    err = capsys.readouterr().err
    assert "link.max_yawspeed_deg_s = 900" in err and "<= 360" in err
    assert not started and not out.exists()
