"""Station configs: every file in config/ validates; bad values name key, value and allowed range."""
from __future__ import annotations

from pathlib import Path

import pytest
import yaml

from app.config import StationConfigError, check_main, load, parse_box, validate_dict

CONFIG_DIR = Path(__file__).resolve().parents[2] / "config"
STATION_FILES = sorted(CONFIG_DIR.glob("*.yaml"))


def test_every_station_file_is_present() -> None:
    names = {p.stem for p in STATION_FILES}
    assert {"demo", "replay", "px4_sitl", "ardupilot_sitl", "field_px4", "field_ardupilot"} <= names


@pytest.mark.parametrize("path", STATION_FILES, ids=lambda p: p.name)
def test_station_file_validates(path: Path) -> None:
    config = load(path)
    assert config.station == path.stem
    config.follow_config()  # the controller accepts its section too
    config.link.link_config()  # and the link its own


@pytest.mark.parametrize(
    ("data", "fragments"),
    [
        ({"link": {"setpoint_rate_hz": 500}}, ["link.setpoint_rate_hz", "500", "<= 100"]),
        ({"link": {"autopilot": "inav"}}, ["link.autopilot", "'inav'", "px4", "ardupilot"]),
        ({"link": {"bogus": 1}}, ["link.bogus", "unknown key", "setpoint_rate_hz"]),
        ({"camera": {"hfov_deg": "wide"}}, ["camera.hfov_deg", "'wide'"]),
        ({"tracker": {"precision": "int8"}}, ["tracker.precision", "bf16", "fp32"]),
        ({"target": {"box": "1,2,3"}}, ["target.box", "X,Y,W,H"]),
        ({"control": {"follow": {"score_threshold": 7}}}, ["control.follow", "score_threshold", "7"]),
        ({"control": {"video_stall_hover_s": 2, "video_stall_hold_s": 1}}, ["video_stall_hold_s"]),
        ({"link": {"setpoint_rate_hz": 40, "max_setpoint_rate_hz": 30}}, ["max_setpoint_rate_hz", "30", "at least"]),
        ({"link": {"send_on_new_command": "often"}}, ["link.send_on_new_command", "'often'"]),
        ({"tracker": {"postprocess": {"window_influence": 1.5}}}, ["tracker.postprocess", "window_influence", "[0.0, 1.0]"]),
        ({"tracker": {"postprocess": {"windw": 0.5}}}, ["tracker.postprocess", "windw", "window_influence"]),
        ({"typo_section": {}}, ["typo_section", "unknown key", "link"]),
    ],
)
def test_bad_values_name_key_value_and_range(data: dict, fragments: list[str]) -> None:
    with pytest.raises(StationConfigError) as info:
        validate_dict(data, "test.yaml")
    text = str(info.value)
    for fragment in fragments:
        assert fragment in text, (fragment, text)


def test_check_config_cli_exit_codes(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    good = tmp_path / "good.yaml"
    good.write_text(yaml.safe_dump({"station": "good", "link": {"url": "udpin://0.0.0.0:14540"}}))
    bad = tmp_path / "bad.yaml"
    bad.write_text("link:\n  max_yawspeed_deg_s: -5\n")
    assert check_main([str(good)]) == 0
    assert check_main([str(bad)]) == 1
    err = capsys.readouterr().err
    assert "link.max_yawspeed_deg_s = -5" in err and ">= 0.0" in err


def test_parse_box_pixels_and_normalized() -> None:
    assert parse_box("10,20,30,40") == ((10.0, 20.0, 30.0, 40.0), False)
    assert parse_box("0.1,0.2,0.3,0.4n") == ((0.1, 0.2, 0.3, 0.4), True)
    for bad in ("1,2,3", "0,0,0,5", "nan,1,2,3", "0.5,0.5,2,0.1n"):
        with pytest.raises(ValueError):
            parse_box(bad)


def test_resolved_config_round_trips() -> None:
    config = load(CONFIG_DIR / "demo.yaml")
    again = validate_dict(yaml.safe_load(config.to_yaml()), "resolved")
    assert again == config


def test_tracker_postprocess_reaches_the_sgdvit_tracker() -> None:
    from app.config import TrackerSection
    from app.pipeline import build_tracker

    tracker = build_tracker(TrackerSection(postprocess={"window_influence": 0.7, "penalty_k": 0.1}))
    assert tracker.config.window_influence == 0.7
    assert tracker.config.penalty_k == 0.1
    assert tracker.config.lr == 0.32  # the rest keep the reference values
