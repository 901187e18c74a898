"""Per-autopilot tunes (flight.control.follow_config.AUTOPILOT_TUNES): laid under the station's own control.follow
(the station's keys win) and applied by `bench control` per fitted vehicle (the app: tests/app/test_app_config.py)."""
from __future__ import annotations

import json

import pytest

from flight.control.follow_config import AUTOPILOT_TUNES, FollowConfig, tuned
from flight.control.types import ConfigError
from flight.sim.control_bench import bench_main


def test_px4_tune_changes_only_what_it_names() -> None:
    plain, px4 = FollowConfig(), FollowConfig.for_autopilot("px4", {})
    assert px4.limits.max_forward_accel_m_s2 == 4.4 and px4.limits.max_lateral_m_s == 4.0
    assert px4.gains.catch_up_gain == 5.0 and px4.orbit.radius_ki == 0.5
    assert px4.orbit.rate_deg_s == plain.orbit.rate_deg_s and px4.orbit.speed_ki == plain.orbit.speed_ki
    assert (px4.limits.max_forward_m_s, px4.limits.max_lateral_accel_m_s2) == (plain.limits.max_forward_m_s,
                                                                              plain.limits.max_lateral_accel_m_s2)
    assert px4.gains.yaw == plain.gains.yaw and px4.gains.distance == plain.gains.distance
    assert FollowConfig.for_autopilot("ardupilot", {}) == plain == FollowConfig.for_autopilot(None, {})


def test_the_station_keys_win_over_the_tune_and_the_tune_table_is_not_mutated() -> None:
    before = json.dumps(AUTOPILOT_TUNES, sort_keys=True)
    config = FollowConfig.for_autopilot("px4", {"limits": {"max_forward_accel_m_s2": 2.0},
                                                "gains": {"distance": {"kp": 0.7}}, "follow_distance_m": 15.0})
    assert config.limits.max_forward_accel_m_s2 == 2.0  # the station's
    assert config.limits.max_lateral_m_s == 4.0  # the tune's, beside it in the same section
    assert config.gains.catch_up_gain == 5.0 and config.gains.distance.kp == 0.7
    assert config.follow_distance_m == 15.0
    assert json.dumps(AUTOPILOT_TUNES, sort_keys=True) == before


def test_unknown_autopilot_and_bad_station_keys_are_named() -> None:
    with pytest.raises(ConfigError, match=r"autopilot='inav' has no follow tune; allowed one of \['ardupilot', 'px4'\]"):
        tuned("inav", {})
    with pytest.raises(ConfigError, match=r"unknown key limits.max_forwrd_accel_m_s2"):
        FollowConfig.for_autopilot("px4", {"limits": {"max_forwrd_accel_m_s2": 2.0}})
    with pytest.raises(ConfigError, match=r"catch_up_gain"):
        FollowConfig.for_autopilot("px4", {"gains": {"catch_up_gain": 50.0}})


def test_bench_flies_each_vehicle_with_its_tune_and_untuned_on_request(capsys: pytest.CaptureFixture[str]) -> None:
    assert bench_main(["--scenario", "lost_2s", "--no-margins", "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["vehicles"]["px4"]["tune"] == AUTOPILOT_TUNES["px4"]
    assert out["vehicles"]["ardupilot"]["tune"] == {}
    assert bench_main(["--scenario", "lost_2s", "--no-margins", "--json", "--untuned", "--vehicle", "px4"]) == 0
    assert json.loads(capsys.readouterr().out)["vehicles"]["px4"]["tune"] == {}
