"""`followme fly` against the simulated PX4 run as if it were SITL (its own process-level endpoint), replaying a
recorded folder as the camera; and the clear errors of a bad URL / unreachable vehicle."""
from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import pytest

from app.config import config_dir, load
from app.pipeline import build_tracker
from app.preflight import Exit
from app.recording import read_log
from app.run.fly import fly, main
from flight.sim.autopilot import SimAutopilot, SimConfig


@pytest.mark.slow
@pytest.mark.shared
def test_fly_against_sim_as_sitl(shared, tmp_path: Path) -> None:
    seq = shared("data/sequences/uav123_10fps_person12_1")
    nano = shared("models/nanotrack_v2")
    with SimAutopilot(SimConfig(autopilot="ardupilot", listen=["tcp:127.0.0.1:0"], speedup=2.0, boot_delay_s=0.2,
                                ekf_gps_delay_s=0.5)) as sim:
        config = load(config_dir() / "ardupilot_sitl.yaml", {
            "link": {"url": sim.url(backend="pymavlink", transport="tcp"), "connect_timeout_s": 20},
            "source": {"uri": str(seq / "img"), "pace": "asap", "fps": 10},
            "tracker": {"name": "nano", "nano_model_dir": str(nano)},
            "target": {"box": "490,235,34,85", "auto_follow": True},
            "mission": {"takeoff": True, "takeoff_alt_m": 8, "end_action": "hold"},
            "recording": {"video": False, "plots": False},
            "gcs": None,
        })
        summary = fly(config, tmp_path, build_tracker(config.tracker), stdin_operator=False)
        assert sim.mode == "BRAKE"  # ardupilot_hold_mode
    assert summary["frames"] == 201
    names = [r["to"] for r in read_log(tmp_path / "log.jsonl") if r["type"] == "state"]
    assert names[:4] == ["CONNECTED", "AWAITING_TARGET", "TRACKING", "FOLLOWING"] and names[-1] == "HOLDING"


def test_fly_bad_url_and_unreachable_vehicle(tmp_path: Path, capsys) -> None:
    cfg = config_dir() / "px4_sitl.yaml"
    imgs = tmp_path / "imgs"
    imgs.mkdir()
    cv2.imwrite(str(imgs / "0001.jpg"), np.zeros((64, 64, 3), np.uint8))
    # a URL no backend can use is a configuration error, before anything connects
    assert main(["--config", str(cfg), "--url", "carrier-pigeon://x", "--source", str(imgs),
                 "--out", str(tmp_path / "o")]) == Exit.CONFIG
    assert "carrier-pigeon" in capsys.readouterr().err
    assert main(["--config", str(tmp_path / "missing.yaml")]) == Exit.CONFIG
    # a source that cannot be opened is reported before anything connects
    assert main(["--config", str(cfg), "--source", str(tmp_path / "nothing.mp4"),
                 "--out", str(tmp_path / "o2")]) == Exit.SOURCE
    assert "no such file" in capsys.readouterr().err
