"""`followme bench load`: a tiny run of both cases gives the documented structure (no timings asserted)."""
from __future__ import annotations

import json
import multiprocessing

import pytest

from app import cli


@pytest.mark.timeout(400)
def test_load_bench_json_structure(capsys: pytest.CaptureFixture[str]) -> None:
    code = cli.main(["bench", "load", "--seconds", "2", "--tracker", "oracle", "--viewers", "2", "--pollers", "2",
                     "--mavlink-hz", "20", "--json"])
    assert code == 0
    out = capsys.readouterr().out
    res = json.loads(out[out.index("{"):])
    for name in ("quiet", "loaded"):
        assert {"setpoint_hz", "setpoint_jitter_ms_p99", "latency_ms_median", "latency_ms_p95", "track_ms_median",
                "frames", "frames_dropped", "error"} <= set(res[name])
        assert res[name]["error"] is None
    assert "load" not in res["quiet"]
    load = res["loaded"]["load"]
    assert load["polls"] > 0 and load["commands"] > 0 and load.get("video_bytes", 0) > 0
    assert load["cpu_frac_of_a_core"] > 0 and res["load_asked"]["nice"] == 19  # the clients' own cost, niced
    assert {"setpoint_hz_ratio", "latency_median_ratio", "latency_p95_ratio", "targets"} <= set(res)
    gcs = res["loaded"]["gcs"]  # the station default: the ground station in its own process, its CPU share measured
    assert gcs["process"] is True and gcs["cpu_frac_of_a_core"] > 0
    assert not multiprocessing.active_children()  # the load and ground-station processes are gone
