"""Closed loop in the synthetic world for 60 simulated seconds (oracle tracker: this is about the pipeline,
the controller, the link and the simulated PX4 together, not about the network)."""
from __future__ import annotations

from pathlib import Path

import pytest

from sim_tests.app_scenarios import command_violations, run_scenario, setpoint_violations, station


@pytest.mark.slow
def test_closed_loop_60_sim_seconds_keeps_target_centred_and_range(tmp_path: Path) -> None:
    res = run_scenario(tmp_path, seconds=60.0, land=True)
    assert res.error is None, res.error
    s = res.summary
    print({k: s.get(k) for k in ("frames", "center_within_15pct_frac", "range_err_frac", "range_within_20pct_frac",
                                 "latency_ms_median", "setpoint_hz", "world_frames_dropped", "wall_s")})
    frames = res.frames()
    following = [f for f in frames if f["state"] in ("FOLLOWING", "LOST")]
    # 60 s at 30 fps, minus the frames a loaded machine may skip
    assert len(following) >= 0.75 * 60 * 30, (len(following), s.get("world_frames_dropped"))
    assert s["center_within_15pct_frac"] >= 0.90, s
    assert s["range_within_20pct_frac"] >= 0.90, s
    assert s["range_err_frac"] < 0.20, s
    assert "LOST" not in res.state_names()  # the target never left the view
    assert s["landed"] is True
    config = station()
    assert not setpoint_violations(res.sim, config)
    assert not command_violations(res.records, config)
    # the vehicle actually flew after the target (the loop is closed): it moved tens of metres
    n, e, _ = frames[-1]["vehicle"]["ned_m"]
    assert (n**2 + e**2) ** 0.5 > 20.0
