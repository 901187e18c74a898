"""Station configs: every file in config/ validates; bad values name key, value and allowed range."""
from __future__ import annotations

from pathlib import Path

import pytest
import yaml

from app.check_config import check_main
from app.config import StationConfigError, load, parse_box, validate_dict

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
        ({"link": {"setpoint_rate_hz": 500}}, ["link.setpoint_rate_hz", "500", "<= 200.0"]),
        # strict: no string for a number, no 'yes' for true (every section, the link's and the gcs section too)
        ({"link": {"max_forward_m_s": "5"}}, ["link.max_forward_m_s = '5'", "valid number", ">= 0.0 and <= 30.0"]),
        ({"link": {"send_on_new_command": "yes"}}, ["link.send_on_new_command = 'yes'", "true or false"]),
        ({"source": {"fps": "30"}}, ["source.fps = '30'", "> 0.0 and <= 240.0"]),
        ({"source": {"loop": "yes"}}, ["source.loop = 'yes'", "true or false"]),
        ({"camera": {"width_px": 640.5}}, ["camera.width_px = 640.5", "valid integer", ">= 16 and <= 8192"]),
        ({"target": {"auto_follow": 1}}, ["target.auto_follow = 1", "true or false"]),
        ({"recording": {"video": "no"}}, ["recording.video = 'no'", "true or false"]),
        ({"mission": {"takeoff_alt_m": "10"}}, ["mission.takeoff_alt_m = '10'", ">= 1.0 and <= 120.0"]),
        ({"sim": {"speedup": "2"}}, ["sim.speedup = '2'", "float >= 0.05 and <= 10.0 or one of ['auto']"]),
        ({"sim": {"speedup": 20}}, ["sim.speedup = 20", "float >= 0.05 and <= 10.0 or one of ['auto']"]),
        ({"world": {"seed": "7"}}, ["world.seed = '7'", "valid integer"]),
        ({"control": {"rate_hz": "20"}}, ["control.rate_hz = '20'", ">= 2.0 and <= 200.0"]),
        ({"gcs": {"web": {"port": "8080"}}}, ["gcs.web.port = '8080'", ">= 0 and <= 65535"]),
        ({"gcs": {"web": {"public_video": "yes"}}}, ["gcs.web.public_video = 'yes'", "true or false"]),
        ({"link": {"request_rates_hz": {"ATTITUDE": 500}}}, ["link.request_rates_hz.ATTITUDE = 500", "<= 200.0"]),
        ({"link": {"link_loss_s": 61}}, ["link.link_loss_s = 61", "<= 60.0"]),
        ({"link": {"max_forward_m_s": 31}}, ["link.max_forward_m_s = 31", "<= 30.0"]),
        ({"link": {"autopilot": "inav"}}, ["link.autopilot", "'inav'", "one of ['px4', 'ardupilot']"]),
        ({"link": {"bogus": 1}}, ["link.bogus", "unknown key", "setpoint_rate_hz"]),
        ({"camera": {"hfov_deg": "wide"}}, ["camera.hfov_deg", "'wide'"]),
        ({"tracker": {"precision": "int8"}}, ["tracker.precision", "bf16", "fp32"]),
        ({"target": {"box": "1,2,3"}}, ["target.box", "X,Y,W,H"]),
        ({"control": {"follow": {"score_threshold": 7}}}, ["control.follow", "score_threshold", "7"]),
        ({"control": {"video_stall_hover_s": 2, "video_stall_hold_s": 1}}, ["video_stall_hold_s"]),
        ({"link": {"setpoint_rate_hz": 40, "max_setpoint_rate_hz": 30}}, ["max_setpoint_rate_hz", "30", "at least"]),
        ({"link": {"send_on_new_command": "often"}}, ["link.send_on_new_command", "'often'"]),
        ({"tracker": {"postprocess": {"window_influence": 1.5}}}, ["tracker.postprocess", "window_influence=1.5 is out of range; allowed a number in 0.0..1.0"]),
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


def test_yaml_ints_are_fine_for_float_fields() -> None:
    config = validate_dict({"link": {"max_forward_m_s": 4, "link_loss_s": 1}, "source": {"fps": 10}})
    assert config.link.max_forward_m_s == 4.0 and isinstance(config.link.link_loss_s, float)
    assert isinstance(config.source.fps, float)


def test_the_link_section_is_the_link_config() -> None:
    # one definition: every link setting of the station file is LinkConfig's own field, with its limits and
    # default; the section adds only where to connect
    from app.config import LinkSection, StationConfig
    from flight.link.config import LinkConfig

    assert StationConfig.model_fields["link"].annotation is LinkSection and issubclass(LinkSection, LinkConfig)
    assert set(LinkSection.model_fields) - set(LinkConfig.model_fields) == {"url", "autopilot", "backend"}
    for name, info in LinkConfig.model_fields.items():
        section = LinkSection.model_fields[name]
        assert (section.annotation, section.metadata, section.default) == (info.annotation, info.metadata,
                                                                           info.default), name
    station = validate_dict({"link": {"max_forward_m_s": 4.5, "connect_timeout_s": 12}})
    assert station.link.link_config() == LinkConfig(max_forward_m_s=4.5, connect_timeout_s=12.0)
    assert type(station.link.link_config()) is LinkConfig
    assert validate_dict({}).link.link_config() == LinkConfig()  # the same defaults


def test_link_section_refuses_what_link_config_refuses() -> None:
    from pydantic import ValidationError

    from app.config import LinkSection

    with pytest.raises(ValidationError) as info:
        LinkSection(max_forward_m_s="5", send_on_new_command="yes")  # accepted before issue 15
    assert {err["loc"] for err in info.value.errors()} == {("max_forward_m_s",), ("send_on_new_command",)}


def test_check_config_cli_exit_codes(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    good = tmp_path / "good.yaml"
    good.write_text(yaml.safe_dump({"station": "good", "link": {"url": "udpin://0.0.0.0:14540"}}))
    bad = tmp_path / "bad.yaml"
    bad.write_text("link:\n  max_yawspeed_deg_s: -5\n")
    assert check_main([str(good)]) == 0
    assert check_main([str(bad)]) == 1
    out = capsys.readouterr().out
    assert "link.max_yawspeed_deg_s = -5" in out and ">= 0.0" in out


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


def test_the_app_applies_the_links_autopilot_tune_under_the_link_clamps() -> None:
    px4 = validate_dict({"link": {"autopilot": "px4", "max_lateral_m_s": 3.0}}).follow_config()
    assert px4.limits.max_forward_accel_m_s2 == 4.4 and px4.gains.catch_up_gain == 5.0
    assert px4.limits.max_lateral_m_s == 3.0  # the link's last-line clamp is tighter than the tune's 4 m/s
    ardu = validate_dict({"link": {"autopilot": "ardupilot"}}).follow_config()
    assert ardu.limits.max_forward_accel_m_s2 == 3.0 and ardu.gains.catch_up_gain == 2.0
    own = validate_dict({"link": {"autopilot": "px4"},
                          "control": {"follow": {"gains": {"catch_up_gain": 1.0}}}}).follow_config()
    assert own.gains.catch_up_gain == 1.0
