"""One safe stop for every way of ending, in a real process: SIGTERM to `followme fly` against the simulated
ArduPilot (run as if it were SITL, TCP on an ephemeral 127.0.0.1 port), SIGHUP / SIGINT to `followme replay`.
Each ends with zero velocity and the hold mode, a finished log with the reason, the summary and a playable video."""
from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import cv2
import numpy as np
import pytest
import yaml

from app.config import config_dir
from app.recording import read_log
from flight.sim.autopilot import SimAutopilot, SimConfig

ROOT = Path(__file__).resolve().parents[1]
W, H = 320, 180


def _moving_target(folder: Path, n: int) -> Path:
    folder.mkdir(parents=True)
    for i in range(n):
        img = np.full((H, W, 3), 90, np.uint8)
        x = 140 + int(20 * np.sin(i / 15))
        cv2.rectangle(img, (x, 70), (x + 30, 110), (20, 40, 230), -1)
        cv2.imwrite(str(folder / f"{i:06d}.png"), img)
    return folder


def _start(args: list[str], out: Path) -> subprocess.Popen:
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    return subprocess.Popen([sys.executable, "-m", "app.cli", *args, "--out", str(out)], cwd=ROOT, env=env,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


def _wait_following(proc: subprocess.Popen, out: Path, timeout_s: float = 120.0) -> None:
    deadline = time.monotonic() + timeout_s
    log = out / "log.jsonl"
    while time.monotonic() < deadline:
        if proc.poll() is not None:
            raise AssertionError(f"ended early ({proc.returncode}): {proc.stderr.read()[-3000:]}")
        if log.is_file() and any(r.get("to") == "FOLLOWING" for r in read_log(log)):
            time.sleep(1.0)  # a few frames while following
            return
        time.sleep(0.2)
    proc.kill()
    raise AssertionError("never reached FOLLOWING")


def _check_records(out: Path, name: str) -> None:
    records = read_log(out / "log.jsonl")
    end = records[-1]
    assert end["type"] == "end" and end["reason"] == f"signal {name}" and end["final_state"] == "HOLDING"
    assert any(r.get("event") == "signal" and r.get("signal") == name for r in records)
    states = [r for r in records if r["type"] == "state"]
    assert states[-1]["to"] == "HOLDING" and name in states[-1]["reason"]
    summary = json.loads((out / "summary.json").read_text())
    assert summary["end_reason"] == f"signal {name}"
    frames = sum(1 for r in records if r["type"] == "frame")
    cap = cv2.VideoCapture(str(out / "video.mp4"))
    n = 0
    while cap.read()[0]:
        n += 1
    cap.release()
    # every frame record is in the video, less the ones the recorder's bounded queue dropped (counted) rather than
    # delay the loop: on a loaded machine a few are
    video = end.get("video_stats") or {}
    dropped = video.get("video_frames_dropped") or 0
    assert frames > 0 and abs(n - (frames - dropped)) <= 1, (n, frames, video)


@pytest.mark.slow
def test_sigterm_to_fly_runs_the_safe_stop(tmp_path: Path) -> None:
    imgs = _moving_target(tmp_path / "imgs", 300)
    station = yaml.safe_load((config_dir() / "ardupilot_sitl.yaml").read_text())
    station["link"]["connect_timeout_s"] = 30
    station["source"] = {"uri": str(imgs), "pace": "realtime", "fps": 10}
    station["tracker"] = {"name": "mil"}
    station["mission"] = {"takeoff": True, "takeoff_alt_m": 5, "end_action": "land"}
    station["recording"] = {"plots": False}
    path = tmp_path / "ap.yaml"
    path.write_text(yaml.safe_dump(station))
    out = tmp_path / "out"
    with SimAutopilot(SimConfig(autopilot="ardupilot", listen=["tcp:127.0.0.1:0"], speedup=2.0, boot_delay_s=0.2,
                                ekf_gps_delay_s=0.5)) as sim:
        url = sim.url(backend="pymavlink", transport="tcp")
        proc = _start(["fly", "--config", str(path), "--url", url, "--box", "140,70,30,40", "--auto-follow"], out)
        try:
            _wait_following(proc, out)
            assert sim.mode == "GUIDED"
            proc.send_signal(signal.SIGTERM)
            _, err = proc.communicate(timeout=60)
        finally:
            if proc.poll() is None:
                proc.kill()
        assert proc.returncode == 128 + signal.SIGTERM, err[-3000:]
        assert "stopped by SIGTERM; the safe stop ran" in err and "Traceback" not in err
        assert sim.mode == "BRAKE"  # the link's safe stop: zero velocity, then hold (not the mission's land)
        last = sim.setpoints[-1].fields
        assert all(abs(last.get(k) or 0.0) < 1e-6 for k in ("vx", "vy", "vz", "yaw_rate")), last
    _check_records(out, "SIGTERM")


@pytest.mark.slow
@pytest.mark.parametrize("sig", [signal.SIGHUP, signal.SIGINT])
def test_sighup_and_sigint_to_replay_run_the_safe_stop(tmp_path: Path, sig: signal.Signals) -> None:
    imgs = _moving_target(tmp_path / "imgs", 300)
    out = tmp_path / "out"
    proc = _start(["replay", str(imgs), "--box", "140,70,30,40", "--tracker", "mil", "--realtime", "--fps", "10",
                   "--speedup", "2"], out)
    try:
        _wait_following(proc, out)
        proc.send_signal(sig)
        _, err = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
    name = signal.Signals(sig).name
    assert proc.returncode == 128 + sig, err[-3000:]
    assert f"stopped by {name}; the safe stop ran" in err and "Traceback" not in err
    _check_records(out, name)
