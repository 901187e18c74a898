"""What a run leaves in its folder (app/pipeline/records.py): frame records, the rate summary, summary.json."""
from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from app.config import validate_dict
from app.ingest import Frame
from app.pipeline.records import RunRecords, frame_record, setpoint_rate_hz
from flight.control.types import VehicleState

W, H = 200, 100


def _frame(truth: dict | None = None) -> Frame:
    return Frame(np.zeros((H, W, 3), np.uint8), 7, 12.5, 0.25, truth=truth)


def _vehicle() -> VehicleState:
    return VehicleState(time_s=1.0, ned_position_m=(1.0, 2.0, -10.0), yaw_deg=90.0, relative_alt_m=10.0,
                        flight_mode="OFFBOARD", armed=True, in_air=True)


def test_a_frame_record_carries_box_offsets_truth_and_the_vehicle() -> None:
    rec = frame_record(_frame({"box": [50, 25, 20, 10], "range_m": 18.0}), state="FOLLOWING",
                       box=[120.0, 40.0, 20.0, 20.0], score=0.9, track_ms=3.0, command=None, phase="FOLLOWING",
                       vehicle=_vehicle())
    assert (rec["type"], rec["t_s"], rec["index"], rec["width_px"], rec["height_px"]) == ("frame", 12.5, 7, W, H)
    assert rec["offset_x_norm"] == pytest.approx(130 / W - 0.5)
    assert rec["offset_y_norm"] == pytest.approx(50 / H - 0.5)
    assert rec["box_h_norm"] == pytest.approx(0.2)
    assert rec["truth_offset_x_norm"] == pytest.approx(60 / W - 0.5) and rec["truth_range_m"] == 18.0
    assert rec["vehicle"] == {"ned_m": [1.0, 2.0, -10.0], "yaw_deg": 90.0, "alt_m": 10.0, "mode": "OFFBOARD",
                              "armed": True, "gimbal_pitch_deg": None}  # None: no gimbal reported


def test_no_box_means_no_offsets() -> None:
    rec = frame_record(_frame(), state="TRACKING", box=None, score=None, track_ms=None, command=None, phase=None,
                       vehicle=_vehicle())
    assert "offset_x_norm" not in rec and "truth_box" not in rec


@pytest.mark.parametrize(
    ("times", "since", "rate"),
    [
        ([0.0, 0.05, 0.1, 0.15, 0.2], 0.0, 20.0),
        ([0.0, 0.05, 1.0, 1.1, 1.2], 1.0, 10.0),  # only since follow started
        ([0.0, 0.1], None, None),  # never followed
        ([0.0, 0.1], 0.05, None),  # one setpoint is no rate
    ],
)
def test_setpoint_rate_since_follow_started(times, since, rate) -> None:
    assert setpoint_rate_hz(times, since) == (None if rate is None else pytest.approx(rate))


def _records(tmp_path: Path, distance_mode: str = "ground_range") -> RunRecords:
    config = validate_dict({"station": "unit", "recording": {"video": False, "plots": False},
                            "control": {"follow": {"distance_mode": distance_mode}}})
    return RunRecords(tmp_path / "run", config, config.follow_config())


def test_the_run_folder_gets_the_config_and_the_summary(tmp_path: Path) -> None:
    records = _records(tmp_path)
    assert "station: unit" in (tmp_path / "run" / "config.yaml").read_text()
    records.flog.write({"type": "state", "t_s": 0.0, "from": "DISCONNECTED", "to": "CONNECTED", "reason": "x"})
    summary = records.finish({"type": "end", "t_s": 1.0, "reason": "stopped"}, {"forward_m_s": 1.5})
    assert summary["max_abs_command"] == {"forward_m_s": 1.5} and summary["video"] is None
    assert json.loads((tmp_path / "run" / "summary.json").read_text())["log"] == str(records.flog.path)


def test_the_desired_range_is_fixed_at_the_first_following_frame(tmp_path: Path) -> None:
    records = _records(tmp_path)
    following = {"state": "FOLLOWING"}
    assert "desired_range_m" not in records.with_desired_range({"state": "TRACKING"}, _frame({"range_m": 30.0}))
    assert records.with_desired_range(dict(following), _frame({"range_m": 30.0}))["desired_range_m"] == \
        records.follow_config.follow_distance_m
    records = _records(tmp_path, distance_mode="box_height")
    assert records.with_desired_range(dict(following), _frame({"range_m": 30.0}))["desired_range_m"] == 30.0
    assert records.with_desired_range(dict(following), _frame({"range_m": 12.0}))["desired_range_m"] == 30.0


def test_the_overlay_is_drawn_only_when_someone_looks(tmp_path: Path) -> None:
    config = validate_dict({"station": "unit", "recording": {"video": False, "plots": False,
                                                             "annotate_every_frame": False}})
    records = RunRecords(tmp_path / "run", config, config.follow_config())
    rec = {"box": None, "score": None, "state": "TRACKING", "command": None}
    records.overlay(_frame(), rec, 30.0, None, wanted=False)
    assert records.latest_annotated is None
    records.overlay(_frame(), rec, 30.0, None, wanted=True)
    assert records.latest_annotated is not None and records.latest_annotated.shape == (H, W, 3)
