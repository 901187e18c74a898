"""The gimbal in the closed loop: the synthetic world rendered through the gimbal attitude the link reports, the
simulated autopilot's gimbal manager (PX4 personality; both backends: pymavlink, and MAVSDK's Gimbal plugin, PX4's
default) commanded over MAVLink; the oracle
tracker (this is about control, not the network). Target: the target's vertical offset within 10 % of the image
height in >= 95 % of the frames while following; every velocity and gimbal setpoint within the limits.

The figure for the README: `vertical_within_10pct_frac` in the run's summary.json (printed per backend).
"""
from __future__ import annotations

import math
from pathlib import Path

import pytest

from sim_tests.app_scenarios import command_violations, run_scenario, setpoint_violations, station

# Following at 35 m from 12 m up the target lies 19 deg below the horizon, 11 deg above the fixed mount's 30 deg
# axis (a fifth of the image height off centre): only a gimbal centres it there, while the vehicle keeps its
# distance (the station's demo geometry, 22 m, matches the mount and says nothing about the gimbal).
FAR = {"control": {"follow": {"follow_distance_m": 35.0}}, "world": {"start_range_m": 35.0}}
GIMBAL = {**FAR, "sim": {"gimbal": True}, "gimbal": {"enabled": "on"}}
SECONDS = 40.0
BACKENDS = ["pymavlink", "mavsdk"]


def _with_backend(overrides: dict, backend: str) -> dict:
    return {**overrides, "link": {"backend": backend}}


def gimbal_violations(sim, config) -> list[str]:
    """Every gimbal setpoint the simulated manager accepted, against the station's pitch range and rate limit."""
    g = config.gimbal
    lo, hi = sim.gimbal.pitch_range_deg()
    lo, hi = max(lo, g.pitch_min_deg), min(hi, g.pitch_max_deg)
    bad = []
    prev = None
    for sp in sim.gimbal.setpoints:
        if not (math.isfinite(sp.pitch_deg) and lo - 1e-4 <= sp.pitch_deg <= hi + 1e-4):
            bad.append(f"t={sp.sim_time_s:.2f} pitch {sp.pitch_deg}")
        if not (math.isfinite(sp.yaw_deg) and abs(sp.yaw_deg) < 1e-6):
            bad.append(f"t={sp.sim_time_s:.2f} yaw {sp.yaw_deg}")
        if prev is not None:
            allowed = g.max_rate_deg_s * (sp.sim_time_s - prev.sim_time_s + 0.1) + 1e-3  # + receive jitter
            if abs(sp.pitch_deg - prev.pitch_deg) > allowed:
                bad.append(f"t={sp.sim_time_s:.2f} pitch step {sp.pitch_deg - prev.pitch_deg:.2f} > {allowed:.2f}")
        prev = sp
    return bad


def _following(res) -> list[dict]:
    return [f for f in res.frames() if f["state"] == "FOLLOWING"]


def _vertical_ok_frac(frames: list[dict]) -> float:
    ok = [f.get("truth_box") is not None
          and abs((f["truth_box"][1] + f["truth_box"][3] / 2) / f["height_px"] - 0.5) <= 0.10 for f in frames]
    return sum(ok) / len(ok)


@pytest.mark.slow
@pytest.mark.parametrize("backend", BACKENDS)
def test_gimbal_keeps_the_target_vertically_centred(tmp_path: Path, backend: str) -> None:
    overrides = _with_backend(GIMBAL, backend)
    res = run_scenario(tmp_path, seconds=SECONDS, overrides=overrides)
    assert res.error is None, res.error
    s = res.summary
    print(backend, {k: s.get(k) for k in ("frames", "vertical_within_10pct_frac", "center_within_15pct_frac",
                                 "range_err_frac", "range_within_20pct_frac", "gimbal", "gimbal_setpoints_sent",
                                 "setpoint_hz", "wall_s")})
    following = _following(res)
    assert len(following) >= 0.7 * SECONDS * 30
    assert _vertical_ok_frac(following) >= 0.95
    assert s["vertical_within_10pct_frac"] >= 0.95, s
    assert s["range_within_20pct_frac"] >= 0.90, s
    # the gimbal did the work: it was commanded, and it moved the camera away from the fixed mount's pitch
    assert s["gimbal"]["gimbal_found"] and s["gimbal"]["gimbal_steps"] > 0
    assert len(res.sim.gimbal.setpoints) > 0.5 * SECONDS * 20
    pitches = [f["vehicle"]["gimbal_pitch_deg"] for f in following if f["vehicle"].get("gimbal_pitch_deg") is not None]
    assert len(pitches) >= 0.9 * len(following)
    config = station(overrides)
    assert not gimbal_violations(res.sim, config)
    assert not setpoint_violations(res.sim, config)
    assert not command_violations(res.records, config)
    # the safe stop released the gimbal (CONFIGURE -3): nobody in primary control at the end
    assert res.sim.gimbal.primary == (0, 0)


@pytest.mark.slow
@pytest.mark.parametrize("backend", BACKENDS)
def test_without_a_gimbal_the_fixed_mount_is_used(tmp_path: Path, backend: str) -> None:
    """The same geometry, gimbal.enabled auto, a vehicle without one: nothing gimbal-related is sent, the vehicle
    still follows (yaw and distance) and the target sits off centre vertically, as a fixed mount must."""
    overrides = _with_backend(FAR, backend)
    res = run_scenario(tmp_path, seconds=20.0, overrides=overrides)
    assert res.error is None, res.error
    s = res.summary
    print(backend, {k: s.get(k) for k in ("frames", "vertical_within_10pct_frac", "range_within_20pct_frac", "gimbal")})
    assert s["gimbal"]["gimbal_found"] is False and s["gimbal"]["gimbal_steps"] == 0
    assert s["gimbal_setpoints_sent"] == 0
    assert res.sim.gimbal.setpoints == []
    assert all(f["vehicle"].get("gimbal_pitch_deg") is None for f in res.frames())
    following = _following(res)
    assert all(f.get("truth_box") is not None and abs(f["truth_offset_x_norm"]) <= 0.15 for f in following)
    assert s["vertical_within_10pct_frac"] < 0.5, s
    assert s["range_within_20pct_frac"] >= 0.90, s
    assert not setpoint_violations(res.sim, station(overrides))
