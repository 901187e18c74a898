"""Replay each shared evaluation sequence through the whole pipeline against the simulated PX4 (open loop),
with the NanoTrack baseline (fast on 2 cores; this is about the pipeline, not the network)."""
from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import pytest

from app.config import config_dir, load
from app.pipeline import build_tracker
from app.recording import read_log
from app.run.replay import run_replay
from sim_tests.app_scenarios import command_violations, setpoint_violations

SEQUENCES = ["uav123_10fps_boat1", "uav123_10fps_person12_1", "dtb70_MountainBike6"]


@pytest.mark.slow
@pytest.mark.parametrize("name", SEQUENCES)
@pytest.mark.shared
def test_replay_sequence_through_the_pipeline(name: str, shared, tmp_path: Path) -> None:
    seq = shared(f"data/sequences/{name}")
    nano = shared("models/nanotrack_v2")
    images = sorted((seq / "img").glob("*.jpg"))
    first = [float(v) for v in (seq / "groundtruth_rect.txt").read_text().splitlines()[0].replace("\t", ",").split(",")]
    box = ",".join(f"{v:g}" for v in first)
    config = load(config_dir() / "replay.yaml", {
        "source": {"uri": str(seq / "img"), "pace": "asap", "fps": 10},
        "target": {"box": box, "auto_follow": True},
        "tracker": {"name": "nano", "nano_model_dir": str(nano)},
        "sim": {"speedup": 1.5, "boot_delay_s": 0.2, "ekf_gps_delay_s": 0.5},
        "recording": {"plots": True},
    })
    out = tmp_path / name
    sessions: list = []
    summary = run_replay(config, out, build_tracker(config.tracker), on_session=sessions.append)

    # every frame processed, nothing dropped or corrupt
    assert summary["frames"] == len(images)
    assert summary["frames_dropped"] == 0 and summary["frames_corrupt"] == 0
    records = read_log(out / "log.jsonl")
    frames = sorted((r for r in records if r["type"] == "frame"), key=lambda r: r["index"])
    assert [r["index"] for r in frames] == list(range(len(images)))
    # a complete log: every state change with a reason, the end record, the resolved config, the plots
    states = [r for r in records if r["type"] == "state"]
    names = [s["to"] for s in states]
    assert names[:4] == ["CONNECTED", "AWAITING_TARGET", "TRACKING", "FOLLOWING"] and names[-1] == "HOLDING"
    assert set(names[4:-1]) <= {"FOLLOWING", "LOST"}  # a real tracker's score may dip below the threshold
    assert all(s["reason"] for s in states)
    assert records[-1]["type"] == "end" and records[-1]["error"] is None
    assert load(out / "config.yaml").source.uri == str(seq / "img")
    for png in ("offset.png", "range.png", "commands.png", "states.png"):
        assert (out / png).stat().st_size > 1000
    # the video holds every frame
    cap = cv2.VideoCapture(str(summary["video"]))
    n_video = 0
    while cap.read()[0]:
        n_video += 1
    cap.release()
    assert n_video == len(images)
    # commands within the limits, in the log and as received by the autopilot
    assert not command_violations(records, config)
    assert summary["sim_setpoints"] > 0
    assert not setpoint_violations(sessions[0].sim, config)
    following = [r for r in frames if r["state"] == "FOLLOWING" and r.get("offset_x_norm") is not None]
    # tracking goes on while the link engages OFFBOARD; from the first FOLLOWING frame on, it follows
    first = next(i for i, r in enumerate(frames) if r["state"] == "FOLLOWING")
    assert all(r["state"] in ("FOLLOWING", "LOST") for r in frames[first:])
    # as fast as possible, how many frames pass while OFFBOARD engages (~0.2-0.4 s) depends on the machine's speed
    # (41 of this 81-frame clip once): bound the engage in time instead
    assert frames[first]["t_s"] - frames[0]["t_s"] <= 2.0, (first, frames[first]["t_s"] - frames[0]["t_s"])
    assert len(following) >= 0.7 * len(frames[first:])
    # yaw-rate sign follows the target's horizontal offset (outside a small band around the centre)
    ox = np.array([r["offset_x_norm"] for r in following])
    yaw = np.array([r["command"]["yawspeed_deg_s"] for r in following])
    clear = np.abs(ox) > 0.05
    if clear.sum() >= 5:
        agree = float(np.mean(np.sign(yaw[clear]) == np.sign(ox[clear])))
        # a sign bug gives ~0; the derivative and latency-compensation terms legitimately lead the proportional
        # one while the target swings back, more often since the yaw retune for the fitted vehicles (kp 2.2 ->
        # 1.6): 0.88-1.0 measured in as-fast-as-possible replays on 2 cores
        assert agree >= 0.75, agree  # 0.799 once under the parallel test run's load; a sign bug gives ~0
    # latency is measured for the frames that produced a command
    assert summary["latency_ms_median"] is not None and summary["latency_ms_median"] > 0


def test_replay_cli_rejects_bad_box(tmp_path: Path, capsys) -> None:
    from app.run.replay import main

    assert main([str(tmp_path), "--box", "1,2,3", "--out", str(tmp_path / "o")]) == 2
    assert "--box" in capsys.readouterr().err  # the command line, not the station file it overrides
