"""State machine transitions, the JSONL log, annotation, plots and the summary figures."""
from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from app.recording import FlightLog, VideoRecorder, annotate, plot_log, read_log
from app.report import main as report_main
from app.state import AppState, StateError, StateMachine
from app.summary import iou_xywh, success_auc, summarize


def test_transitions_are_logged_with_reasons() -> None:
    t = [0.0]
    sm = StateMachine(lambda: t[0])
    seen = []
    sm.add_listener(seen.append)
    sm.to(AppState.CONNECTED, "link up")
    t[0] = 1.5
    sm.to(AppState.AWAITING_TARGET, "waiting")
    assert [(x.from_state, x.to_state, x.reason, x.time_s) for x in seen] == [
        (AppState.DISCONNECTED, AppState.CONNECTED, "link up", 0.0),
        (AppState.CONNECTED, AppState.AWAITING_TARGET, "waiting", 1.5),
    ]
    assert sm.to(AppState.AWAITING_TARGET, "again") is None  # no self-transition
    with pytest.raises(StateError, match="AWAITING_TARGET -> FOLLOWING"):
        sm.to(AppState.FOLLOWING, "skipping lock-on")


def test_log_is_json_safe_and_survives_a_broken_tail(tmp_path: Path) -> None:
    flog = FlightLog(tmp_path / "log.jsonl")
    flog.write({"type": "frame", "t_s": 0.0, "score": float("nan"), "box": (1, 2, 3, 4), "v": np.float32(2.5)})
    flog.close()
    with (tmp_path / "log.jsonl").open("a") as f:
        f.write('{"type": "fra')
    records = read_log(tmp_path / "log.jsonl")
    assert records == [{"type": "frame", "t_s": 0.0, "score": None, "box": [1, 2, 3, 4], "v": 2.5}]


def _records() -> list[dict]:
    recs = [{"type": "state", "t_s": 0.0, "from": "DISCONNECTED", "to": "CONNECTED", "reason": "x"},
            {"type": "state", "t_s": 0.1, "from": "TRACKING", "to": "FOLLOWING", "reason": "y"}]
    for i in range(20):
        off = 0.05 if i < 18 else 0.3
        x = (0.5 + off) * 640 - 20
        recs.append({"type": "frame", "t_s": 0.1 + i / 30, "state": "FOLLOWING", "width_px": 640, "height_px": 360,
                     "box": [x, 160, 40, 40], "truth_box": [x, 160, 40, 40], "truth_range_m": 20.0 + (i % 3),
                     "desired_range_m": 20.0, "offset_x_norm": off, "offset_y_norm": 0.0, "box_h_norm": 0.11,
                     "latency_ms": 30.0 + i, "command": {"forward_m_s": 1.0, "yawspeed_deg_s": 5.0}})
    recs.append({"type": "end", "t_s": 1.0, "setpoint_hz": 19.8, "final_state": "HOLDING"})
    return recs


def test_summary_figures() -> None:
    s = summarize(_records())
    assert s["frames"] == 20
    assert s["success_auc"] == pytest.approx(success_auc([1.0] * 20))
    assert s["center_within_15pct_frac"] == pytest.approx(18 / 20)
    assert s["range_err_frac"] == pytest.approx(0.05)
    assert s["latency_ms_median"] == pytest.approx(39.5)
    assert s["setpoint_hz"] == 19.8
    assert iou_xywh([0, 0, 10, 10], [5, 0, 10, 10]) == pytest.approx(1 / 3)


def test_plots_and_report_command(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    flog = FlightLog(tmp_path / "log.jsonl")
    for r in _records():
        flog.write(r)
    flog.close()
    paths = plot_log(read_log(tmp_path / "log.jsonl"), tmp_path / "plots")
    assert [p.name for p in paths] == ["offset.png", "range.png", "commands.png", "states.png", "track.png"]
    assert all(p.stat().st_size > 1000 for p in paths)
    assert report_main([str(tmp_path), "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["frames"] == 20
    assert report_main([str(tmp_path / "missing")]) == 2


def test_annotation_and_video(tmp_path: Path) -> None:
    img = np.zeros((120, 160, 3), np.uint8)
    out = annotate(img, box=[10, 10, 30, 30], score=0.9, state="FOLLOWING",
                   command={"forward_m_s": 2, "right_m_s": 0, "down_m_s": 0, "yawspeed_deg_s": 20}, fps=29.5,
                   latency_ms=33.0)
    assert out.shape == img.shape and out.any() and not img.any()
    rec = VideoRecorder(tmp_path / "v.mp4", 30)
    for _ in range(5):
        rec.write(out)
    rec.close()
    assert rec.frames == 5 and rec.path.stat().st_size > 0
