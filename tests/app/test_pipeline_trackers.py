"""The tracker a station names (app/pipeline/trackers.py): where the NanoTrack folder comes from (the station, the
environment, else the NanoTrack v2 the package ships; never an implicit ../shared), the oracle for the synthetic
world, and what a failed load raises."""
from __future__ import annotations

from pathlib import Path

import pytest

from app.config import TrackerSection
from app.eval_oracle import OracleTracker
from app.pipeline.trackers import TRACKER_LOAD_ERRORS, build_tracker, nano_model_dir
from tracker.baselines import NANO_MODEL_ENV, SHIPPED_NANO_MODEL_DIR
from tracker.types import TrackerError


@pytest.mark.parametrize(
    ("configured", "env", "expected"),
    [
        ("/station/nano", "/env/nano", "/station/nano"),  # the station (or --nano-model) first
        (None, "/env/nano", "/env/nano"),
        (None, None, str(SHIPPED_NANO_MODEL_DIR)),  # the shipped copy, never a ../shared beside the clone
        ("", "", str(SHIPPED_NANO_MODEL_DIR)),
    ],
)
def test_the_nano_model_folder_comes_from_the_station_the_environment_or_the_package(monkeypatch, configured, env,
                                                                                     expected) -> None:
    if env is None:
        monkeypatch.delenv(NANO_MODEL_ENV, raising=False)
    else:
        monkeypatch.setenv(NANO_MODEL_ENV, env)
    assert nano_model_dir(configured) == expected


def test_nano_without_a_folder_loads_the_shipped_nanotrack_v2(monkeypatch) -> None:
    import numpy as np

    monkeypatch.delenv(NANO_MODEL_ENV, raising=False)
    tracker = build_tracker(TrackerSection(name="nano"))
    assert tracker.model_dir == SHIPPED_NANO_MODEL_DIR
    assert (SHIPPED_NANO_MODEL_DIR / "LICENSE").is_file() and "HonglinChu/SiamTrackers" in (
        SHIPPED_NANO_MODEL_DIR / "NOTICE.md").read_text(encoding="utf-8")
    frame = np.zeros((120, 160, 3), np.uint8)
    frame[40:80, 60:100] = 255
    tracker.initialize(frame, (60, 40, 40, 40))
    assert tracker.track(frame).ok


def test_the_nano_error_names_every_way_to_give_a_folder(tmp_path: Path) -> None:
    from app.preflight import tracker_problem

    with pytest.raises(TrackerError) as info:
        build_tracker(TrackerSection(name="nano", nano_model_dir=str(tmp_path)))
    assert isinstance(info.value, TRACKER_LOAD_ERRORS)
    text = tracker_problem(TrackerSection(name="nano", nano_model_dir=str(tmp_path)), info.value)
    for setting in ("tracker.nano_model_dir", "--nano-model DIR", f"${NANO_MODEL_ENV}", "shipped"):
        assert setting in text


def test_nano_with_a_folder_missing_its_files_says_which(tmp_path: Path) -> None:
    with pytest.raises(TRACKER_LOAD_ERRORS, match="model file missing"):
        build_tracker(TrackerSection(name="nano", nano_model_dir=str(tmp_path)))


def test_oracle_and_mil_build_without_files() -> None:
    assert isinstance(build_tracker(TrackerSection(name="oracle")), OracleTracker)
    assert build_tracker(TrackerSection(name="mil")).name == "mil"


def test_the_tracking_step_gets_the_sections_threads_and_bad_values_are_refused() -> None:
    import cv2
    import torch
    from pydantic import ValidationError

    from app.pipeline.trackers import set_tracking_threads

    torch_before, cv2_before = torch.get_num_threads(), cv2.getNumThreads()
    try:
        assert set_tracking_threads(TrackerSection(name="sgdvit", threads=1)) == 1 and torch.get_num_threads() == 1
        assert set_tracking_threads(TrackerSection(name="mil", threads=1)) == 1 and cv2.getNumThreads() == 1
        assert set_tracking_threads(TrackerSection(name="sgdvit", threads=None)) is None  # the library's own
        assert set_tracking_threads(TrackerSection(name="oracle")) is None
        assert TrackerSection().threads == 1
    finally:
        torch.set_num_threads(torch_before)
        cv2.setNumThreads(cv2_before)
    for bad in (0, -1, "2", 2.5, True):
        with pytest.raises(ValidationError, match="threads"):
            TrackerSection(threads=bad)
