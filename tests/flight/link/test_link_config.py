"""Unit tests of the link's pure parts: LinkConfig validation, URL parsing, mode numbering, clamping."""
from __future__ import annotations

import math

import pytest

from flight.control.types import BadUrl, ConfigError, FlightMode, VelocityBodyCmd
from flight.link.config import LinkConfig, clamp_command
from flight.link.connection import connect
from flight.link.endpoint import parse_url
from flight.link.modes import copter_mode_number, decode_mode, px4_mode_numbers


@pytest.mark.parametrize(
    ("key", "value", "allowed"),
    [
        ("setpoint_rate_hz", 1.0, "2.5..200"),
        ("command_timeout_s", math.nan, "0.02..2.5"),
        ("max_forward_m_s", -1.0, "0.0..30"),
        ("sysid", 0, "1..255"),
        ("sysid", 1.5, "1..255"),
        ("command_retries", True, "0..10"),
        ("heartbeat_rate_hz", 100.0, "0.0..50"),
        ("max_forward_m_s", "5", "0.0..30"),  # strict: a string is not a number
        ("link_loss_s", math.inf, "0.1..60"),
        ("send_on_new_command", "yes", "[True, False]"),  # strict: 'yes' is not a bool
        ("send_on_new_command", 1, "[True, False]"),
        ("ardupilot_hold_mode", "POSHOLD", "['BRAKE', 'LOITER']"),
    ],
)
def test_config_errors_name_key_value_and_range(key, value, allowed):
    with pytest.raises(ConfigError) as info:
        LinkConfig(**{key: value})
    message = str(info.value)
    assert key in message and repr(value) in message and allowed in message


def test_config_rejects_unknown_hold_mode_and_unknown_keys():
    with pytest.raises(ConfigError, match="max_speed_m_s"):
        LinkConfig.from_mapping({"max_speed_m_s": 3.0})
    with pytest.raises(ConfigError, match="request_rates_hz.ATTITUDE"):
        LinkConfig(request_rates_hz={"ATTITUDE": 1000.0})
    with pytest.raises(ConfigError, match=r"request_rates_hz key 'attitude'"):
        LinkConfig(request_rates_hz={"attitude": 1.0})
    assert LinkConfig.from_mapping({"setpoint_rate_hz": 50}).setpoint_rate_hz == 50
    assert LinkConfig().with_overrides(max_forward_m_s=2.0).max_forward_m_s == 2.0


def test_every_problem_is_named_at_once_and_ints_are_fine_for_float_fields():
    with pytest.raises(ConfigError) as info:
        LinkConfig(max_forward_m_s="5", send_on_new_command="yes")
    assert "link.max_forward_m_s='5'" in str(info.value) and "link.send_on_new_command='yes'" in str(info.value)
    config = LinkConfig(max_forward_m_s=5, request_rates_hz={"ATTITUDE": 20})  # YAML ints
    assert isinstance(config.max_forward_m_s, float) and config.request_rates_hz == {"ATTITUDE": 20.0}


def test_config_is_frozen_and_overrides_are_validated():
    config = LinkConfig()
    with pytest.raises(ValueError, match="frozen"):
        config.max_forward_m_s = 9.0  # type: ignore[misc]
    with pytest.raises(ConfigError, match=r"link.max_forward_m_s=31.0 is out of range; allowed a number in 0.0..30.0"):
        config.with_overrides(max_forward_m_s=31.0)


def test_the_one_set_of_defaults():
    # what a station file without these keys flies, and what connect() uses without a config
    config = LinkConfig()
    assert (config.max_forward_m_s, config.max_backward_m_s, config.max_lateral_m_s, config.max_vertical_m_s,
            config.max_yawspeed_deg_s) == (5.0, 3.0, 3.0, 1.0, 60.0)
    assert config.connect_timeout_s == 30.0 and config.link_loss_s == 1.5 and config.setpoint_rate_hz == 20.0


def test_connect_rejects_unknown_limit_autopilot_and_backend_before_opening_anything():
    with pytest.raises(ConfigError, match="max_sped_m_s"):
        connect("udpin://127.0.0.1:14540", max_sped_m_s=3.0)
    with pytest.raises(ConfigError, match="'px4', 'ardupilot'"):
        connect("udpin://127.0.0.1:14540", autopilot="betaflight")
    with pytest.raises(ConfigError, match="'mavsdk', 'pymavlink'"):
        connect("udpin://127.0.0.1:14540", backend="mavros")


@pytest.mark.parametrize(
    ("url", "mavsdk_url", "pymavlink_url"),
    [
        ("udpin://127.0.0.1:14540", "udpin://127.0.0.1:14540", "udpin:127.0.0.1:14540"),
        ("udp:127.0.0.1:14550", "udpin://127.0.0.1:14550", "udpin:127.0.0.1:14550"),
        ("udpout:127.0.0.1:14550", "udpout://127.0.0.1:14550", "udpout:127.0.0.1:14550"),
        ("tcp:127.0.0.1:5760", "tcpout://127.0.0.1:5760", "tcp:127.0.0.1:5760"),
        ("tcpout://127.0.0.1:5760", "tcpout://127.0.0.1:5760", "tcp:127.0.0.1:5760"),
        ("tcpin://0.0.0.0:5760", "tcpin://0.0.0.0:5760", "tcpin:0.0.0.0:5760"),
        ("serial:///dev/ttyUSB0:921600", "serial:///dev/ttyUSB0:921600", "/dev/ttyUSB0"),
        ("/dev/ttyACM0,115200", "serial:///dev/ttyACM0:115200", "/dev/ttyACM0"),
    ],
)
def test_urls_in_either_spelling_work_for_both_libraries(url, mavsdk_url, pymavlink_url):
    endpoint = parse_url(url)
    assert endpoint.mavsdk_url() == mavsdk_url
    assert endpoint.pymavlink_url() == pymavlink_url


@pytest.mark.parametrize("url", ["", "http://127.0.0.1:80", "udpin://127.0.0.1", "udp:127.0.0.1:99999", "tcp::5760",
                                 "14540", "udpin://127.0.0.1:port"])
def test_bad_urls_name_the_url_and_the_accepted_forms(url):
    with pytest.raises(BadUrl) as info:
        parse_url(url)
    assert repr(url) in str(info.value)
    assert "udpin://HOST:PORT" in str(info.value) and "tcpout://HOST:PORT" in str(info.value)


def test_connect_raises_bad_url():
    with pytest.raises(BadUrl, match="accepted forms"):
        connect("udpni://127.0.0.1:14540", autopilot="ardupilot")


def test_mode_numbering_round_trips():
    for mode in (FlightMode.OFFBOARD, FlightMode.HOLD, FlightMode.RTL, FlightMode.LAND, FlightMode.POSCTL):
        main, sub = px4_mode_numbers(mode)
        assert decode_mode("px4", 1, (main << 16) | (sub << 24)) == mode
    for mode, number in ((FlightMode.GUIDED, 4), (FlightMode.LOITER, 5), (FlightMode.BRAKE, 17), (FlightMode.LAND, 9)):
        assert copter_mode_number(mode) == number
        assert decode_mode("ardupilot", 1, number) == mode
    assert decode_mode("ardupilot", 0, 4) == FlightMode.UNKNOWN  # custom mode flag not set
    with pytest.raises(ConfigError):
        px4_mode_numbers(FlightMode.GUIDED)


def test_clamp_reports_changes_only_when_something_changed():
    cfg = LinkConfig(max_forward_m_s=5.0)
    same = VelocityBodyCmd(forward_m_s=5.0, yawspeed_deg_s=-10.0)
    assert clamp_command(same, cfg) == (same, False)
    out, changed = clamp_command(VelocityBodyCmd(forward_m_s=math.nan), cfg)
    assert changed and out == VelocityBodyCmd()


def test_phase_lock_needs_the_fixed_rate_stream_and_a_margin_below_half_a_period():
    with pytest.raises(ConfigError, match="phase_lock=True needs link.send_on_new_command=False"):
        LinkConfig(phase_lock=True)
    with pytest.raises(ConfigError, match=r"phase_margin_ms=20.0 is out of range; allowed: below half"):
        LinkConfig(setpoint_rate_hz=30.0, send_on_new_command=False, phase_lock=True, phase_margin_ms=20.0)
    cfg = LinkConfig(setpoint_rate_hz=30.0, send_on_new_command=False, phase_lock=True)
    assert cfg.phase_margin_ms == 3.0
