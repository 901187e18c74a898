"""`followme fly` with `source: world` against the simulated autopilot, through the telemetry path only: the
shipped config/*_sitl_world.yaml with just the URL pointed at the simulator's ephemeral port. The world renders
from the link's telemetry; the test never hands the pipeline anything from the simulator's insides."""
from __future__ import annotations

import json
from pathlib import Path

import pytest

from app.config import config_dir, load
from app.pipeline import build_tracker
from app.recording import read_log
from app.run.fly import fly
from flight.sim.autopilot import SimAutopilot, SimConfig

pytestmark = pytest.mark.slow


@pytest.mark.parametrize(("station", "autopilot", "listen", "backend", "transport"), [
    ("px4_sitl_world", "px4", "udp:127.0.0.1:0", "mavsdk", None),
    ("ardupilot_sitl_world", "ardupilot", "tcp:127.0.0.1:0", "pymavlink", "tcp"),
])
def test_fly_world_from_telemetry_follows_and_lands(station, autopilot, listen, backend, transport,
                                                    tmp_path: Path) -> None:
    with SimAutopilot(SimConfig(autopilot=autopilot, listen=[listen], speedup=1.0, boot_delay_s=0.2,
                                ekf_gps_delay_s=0.5)) as sim:
        config = load(config_dir() / f"{station}.yaml", {
            "link": {"url": sim.url(backend=backend, transport=transport), "connect_timeout_s": 20},
            "tracker": {"name": "oracle"},  # the pipeline and the loop, not the network, are under test here
            "mission": {"duration_s": 15.0},
            "recording": {"video": False, "plots": False},
        })
        assert config.source.uri == "world" and config.mission.end_action == "land"
        summary = fly(config, tmp_path, build_tracker(config.tracker), stdin_operator=False)
        assert not sim.truth().in_air  # really down, not just reported
    assert summary["landed"] is True
    assert summary["center_within_15pct_frac"] >= 0.9, summary
    assert summary["frames"] >= 0.6 * 30 * 15  # ~30 fps of wall clock
    on_disk = json.loads((tmp_path / "summary.json").read_text())
    assert on_disk["landed"] is True and on_disk["center_within_15pct_frac"] == summary["center_within_15pct_frac"]
    records = read_log(tmp_path / "log.jsonl")
    names = [r["to"] for r in records if r["type"] == "state"]
    assert names[:4] == ["CONNECTED", "AWAITING_TARGET", "TRACKING", "FOLLOWING"] and names[-1] == "HOLDING"
    failsafes = next(r for r in records if r.get("event") == "failsafes")
    key = "COM_OF_LOSS_T" if autopilot == "px4" else "GUID_TIMEOUT"
    assert failsafes["params"][key] is not None  # read from the autopilot at connect
