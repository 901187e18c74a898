"""`followme fly` with the terminal as the operator (issue 26): no ground station, no box in the station file; the
operator selects the target with `b X,Y,W,H`, follows with `f` and quits with `q`, against the simulated ArduPilot
over TCP on 127.0.0.1, with the NanoTrack v2 the package ships."""
from __future__ import annotations

import io
import json
import time
from pathlib import Path

import cv2
import numpy as np
import pytest

from app.config import config_dir, load
from app.pipeline import build_tracker
from app.recording import read_log
from app.run.fly import fly
from flight.sim.autopilot import SimAutopilot, SimConfig

BOX = (150, 100, 40, 40)  # the textured patch, in pixels of the 320x240 frames


def _frames(folder: Path, n: int = 150) -> None:
    folder.mkdir()
    rng = np.random.default_rng(3)
    patch = rng.integers(0, 255, (BOX[3], BOX[2], 3), dtype=np.uint8)
    for k in range(n):
        img = np.full((240, 320, 3), 110, np.uint8)
        x = BOX[0] + (k % 20) // 4  # a slow sway, so the tracker keeps a confident box
        img[BOX[1]:BOX[1] + BOX[3], x:x + BOX[2]] = patch
        cv2.imwrite(str(folder / f"{k:05d}.png"), img)


class _Operator(io.TextIOBase):
    """stdin for the console: each line once the run's log shows what it waits for (the log is flushed per
    record)."""

    def __init__(self, log_path: Path) -> None:
        self.log_path = log_path
        self.script = [("frame", f"b {','.join(str(v) for v in BOX)}\n"), ("TRACKING", "f\n"), ("FOLLOWING", "q\n")]

    def _seen(self, what: str) -> bool:
        if not self.log_path.is_file():
            return False
        for line in self.log_path.read_text(encoding="utf-8").splitlines():
            record = json.loads(line)
            if (what == "frame" and record.get("type") == "frame") or record.get("to") == what:
                return True
        return False

    def readline(self, size: int = -1) -> str:
        if not self.script:
            return ""
        what, line = self.script.pop(0)
        deadline = time.monotonic() + 30.0
        while not self._seen(what) and time.monotonic() < deadline:
            time.sleep(0.05)
        if what == "FOLLOWING":
            time.sleep(1.0)  # follow a little before quitting
        return line


@pytest.mark.slow
def test_the_terminal_selects_follows_and_quits(tmp_path: Path, monkeypatch, capsys) -> None:
    _frames(tmp_path / "imgs")
    monkeypatch.delenv("FOLLOWME_NANO_MODEL", raising=False)
    with SimAutopilot(SimConfig(autopilot="ardupilot", listen=["tcp:127.0.0.1:0"], speedup=1.0, boot_delay_s=0.2,
                                ekf_gps_delay_s=0.5)) as sim:
        config = load(config_dir() / "ardupilot_sitl.yaml", {
            "link": {"url": sim.url(backend="pymavlink", transport="tcp"), "connect_timeout_s": 20},
            "source": {"uri": str(tmp_path / "imgs"), "pace": "realtime", "fps": 10},
            "tracker": {"name": "nano"},  # the shipped copy
            "target": {"box": None, "auto_follow": False},
            "mission": {"takeoff": True, "takeoff_alt_m": 5, "end_action": "hold"},
            "recording": {"video": False, "plots": False},
            "gcs": None,
        })
        out = tmp_path / "run"
        monkeypatch.setattr("sys.stdin", _Operator(out / "log.jsonl"))
        summary = fly(config, out, build_tracker(config.tracker))
    records = read_log(out / "log.jsonl")
    states = [(r["to"], r["reason"]) for r in records if r["type"] == "state"]
    names = [name for name, _ in states]
    assert ("TRACKING", "operator selection") in states, states
    assert ("FOLLOWING", "terminal") in states, states
    assert names.index("TRACKING") < names.index("FOLLOWING")
    assert summary["end_reason"] == "operator quit"
    err = capsys.readouterr().err
    assert "b X,Y,W,H" in err and "target selected" in err
