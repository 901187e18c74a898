"""`followme bench link` end to end, shortened: one backend, one rate, one second (the simulator in a child)."""
from __future__ import annotations

import json

from flight.sim.bench import link_main


def test_bench_link_json_reports_rate_jitter_and_cpu(capsys):
    assert link_main(["--json", "--seconds", "1", "--rates", "20", "--combos", "pymavlink:ardupilot"]) == 0
    report = json.loads(capsys.readouterr().out)
    (result,) = report["results"]
    assert result["backend"] == "pymavlink" and result["autopilot"] == "ardupilot"
    assert 15.0 < result["achieved_rate_hz"] < 25.0  # generous: the machine is loaded
    assert result["received"] > 10 and result["send_errors"] == 0
    assert 0.0 < result["cpu_share"] < 1.0
