"""`followme bench sim` (flight/sim/probe.py): the simulator's own figures come back with the documented keys, the
curve test flies a curve, and a bad run spec is refused. Loopback only; about 3 s."""
from __future__ import annotations

import json
import math

import pytest

from app import cli
from flight.sim import probe


def test_bench_sim_json_reports_cost_rate_and_round_trip(capsys: pytest.CaptureFixture[str]) -> None:
    assert cli.main(["bench", "sim", "px4:5", "--seconds", "0.6", "--json"]) == 0
    (run,) = json.loads(capsys.readouterr().out.strip().splitlines()[-1])["runs"]
    assert run["autopilot"] == "px4" and run["speedup"] == 5.0
    assert set(run) == {"autopilot", "speedup", "cpu_pct_one_core", "msgs_per_wall_s", "sim_per_wall",
                        "command_round_trip_ms_p50"}
    assert run["msgs_per_wall_s"] > 10.0  # telemetry streams at their default rates
    assert run["sim_per_wall"] > 1.0  # simulated time runs faster than wall time at 5x
    assert math.isfinite(run["command_round_trip_ms_p50"]) and run["command_round_trip_ms_p50"] < 1000.0
    assert run["cpu_pct_one_core"] >= 0.0


def test_curve_turns_right_while_flying_forward() -> None:
    r = probe.curve("px4", speedup=3.0)  # faster starves the 20 Hz stream on a loaded 2-core machine
    # 5 s of 2 m/s and 20 deg/s commanded: at most 10 m and 100 deg, less the vehicle's lag
    assert 3.0 < r["path_m"] <= 10.5
    assert r["displacement_m"] <= r["path_m"] + 1e-9
    assert 45.0 < r["turn_deg"] < 110.0
    assert 0.5 < r["max_speed_m_s"] <= 2.2


def test_bench_sim_refuses_an_unknown_autopilot(capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit) as err:
        cli.main(["bench", "sim", "inav:1"])
    assert err.value.code == 2
    assert "inav" in capsys.readouterr().err
