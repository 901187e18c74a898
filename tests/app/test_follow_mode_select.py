"""Selecting the follow mode (follow | orbit): the web page's POST /api/mode under the same guard as every
control request, the pipeline's rule (a mode change only between a stop and a start), the CLI overrides and the
station file."""
from __future__ import annotations

import argparse
from pathlib import Path

import pytest

from app.config import StationConfigError, config_dir, load, validate_dict
from app.errors import OperatorRefused
from app.gcs import start_ground_station
from app.pipeline import Pipeline
from app.run.fly import add_mode_arguments, mode_overrides
from app.state import AppState
from tests.app.gcs_fakes import FakeControl
from tests.app.test_app_pipeline import BoxTracker, FakeLink, ListSource
from tests.app.test_gcs_web import TOKEN, _cfg, _request


@pytest.fixture
def local():
    control = FakeControl(state="TRACKING")
    gcs = start_ground_station(control, _cfg())
    yield control, gcs
    gcs.stop()


def test_the_mode_is_set_over_the_api_and_shown_in_the_status(local) -> None:
    control, gcs = local
    assert _request(gcs, "GET", "/api/status")[1]["follow_mode"] == "follow"
    code, data, _ = _request(gcs, "POST", "/api/mode", {"mode": "orbit"})
    assert code == 200 and data["ok"] and data["status"]["follow_mode"] == "orbit"
    assert "next follow start" in data["message"] and control.calls == [("set_follow_mode", "orbit")]
    code, body, _ = _request(gcs, "GET", "/")
    assert b'id="follow-mode"' in body and b'value="orbit"' in body


@pytest.mark.parametrize("body", [{"mode": 3}, {}, {"mode": ""}, {"mode": "x" * 40}])
def test_a_malformed_mode_is_400_and_never_reaches_the_pipeline(local, body: dict) -> None:
    control, gcs = local
    code, data, _ = _request(gcs, "POST", "/api/mode", body)
    assert code == 400 and not data["ok"] and control.calls == []


def test_an_unknown_mode_and_a_change_while_following_are_refused_with_the_reason(local) -> None:
    control, gcs = local
    code, data, _ = _request(gcs, "POST", "/api/mode", {"mode": "circle"})
    assert code == 400 and "mode='circle'" in data["error"] and "'orbit'" in data["error"]
    assert _request(gcs, "POST", "/api/follow", {})[0] == 200
    code, data, _ = _request(gcs, "POST", "/api/mode", {"mode": "orbit"})
    assert code == 400 and "stop follow" in data["error"].lower()
    assert control.status().follow_mode == "follow"


def test_the_mode_request_is_guarded_like_every_control_request(local, tmp_path: Path) -> None:
    control, gcs = local
    assert _request(gcs, "POST", "/api/mode", {"mode": "orbit"}, headers={"Origin": "http://evil.example"})[0] == 403
    assert _request(gcs, "POST", "/api/mode", None, headers={"Content-Type": "text/plain"})[0] == 415
    assert control.calls == []
    token_file = tmp_path / "web.token"
    token_file.write_text(TOKEN + "\n")
    remote = start_ground_station(control, _cfg(bind="127.0.0.2", token_file=str(token_file)))
    try:
        assert _request(remote, "POST", "/api/mode", {"mode": "orbit"})[0] == 401
        assert control.calls == []
        code, _, _ = _request(remote, "POST", "/api/mode", {"mode": "orbit"},
                              headers={"Authorization": f"Bearer {TOKEN}"})
        assert code == 200 and control.status().follow_mode == "orbit"
    finally:
        remote.stop()


def _pipeline(tmp_path: Path, **link: object) -> Pipeline:
    config = validate_dict({"station": "unit", "camera": {"width_px": 160, "height_px": 120},
                            "control": {"schedule": "per_frame", "follow": {"distance_mode": "ground_range"}},
                            "link": link, "recording": {"video": False, "plots": False}})
    return Pipeline(config, link=FakeLink(), source=ListSource([]), tracker=BoxTracker(), out_dir=tmp_path / "run")


def test_the_pipeline_switches_mode_only_between_a_stop_and_a_start(tmp_path: Path) -> None:
    pipe = _pipeline(tmp_path)
    pipe.set_follow_mode("orbit")
    assert pipe.status().follow_mode == "orbit" and pipe.control.follow_config.mode == "orbit"
    assert pipe.records.follow_config.hold_distance_m == pipe.follow_config.orbit.radius_m
    for state in (AppState.CONNECTED, AppState.AWAITING_TARGET, AppState.TRACKING, AppState.FOLLOWING):
        pipe.sm.to(state, "test")
    with pytest.raises(OperatorRefused, match="stop follow before switching to 'follow'"):
        pipe.set_follow_mode("follow")
    assert pipe.control.follow_config.mode == "orbit"  # the running follow keeps its mode
    pipe.sm.to(AppState.HOLDING, "operator stop")
    pipe.set_follow_mode("follow")
    assert pipe.status().follow_mode == "follow"


def test_the_pipeline_refuses_an_orbit_the_link_limits_do_not_allow(tmp_path: Path) -> None:
    pipe = _pipeline(tmp_path, max_lateral_m_s=2.0)  # 15 m at 10 deg/s needs 2.62 m/s
    with pytest.raises(ValueError, match=r"orbit.radius_m=15.0 x orbit.rate_deg_s=10.0 .*max_lateral_m_s=2 "):
        pipe.set_follow_mode("orbit")
    assert pipe.status().follow_mode == "follow"


def _args(*argv: str) -> argparse.Namespace:
    parser = argparse.ArgumentParser()
    add_mode_arguments(parser)
    return parser.parse_args(list(argv))


@pytest.mark.parametrize(
    ("argv", "follow"),
    [
        ((), None),
        (("--mode", "orbit"), {"mode": "orbit"}),
        (("--mode", "orbit", "--orbit-radius-m", "12", "--orbit-rate-deg-s", "-8", "--altitude-m", "10",
          "--target-depth-m", "4"),
         {"mode": "orbit", "altitude_m": 10.0, "target_depth_m": 4.0, "orbit": {"radius_m": 12.0, "rate_deg_s": -8.0}}),
    ],
)
def test_cli_flags_become_station_overrides(argv: tuple, follow: dict | None) -> None:
    overrides = mode_overrides(_args(*argv))
    assert overrides == ({"control": {"follow": follow}} if follow else {})
    config = load(config_dir() / "demo.yaml", overrides).follow_config()
    assert config.mode == (follow or {}).get("mode", "follow")


def test_cli_rejects_an_unknown_mode_and_the_station_an_infeasible_orbit() -> None:
    with pytest.raises(SystemExit):
        _args("--mode", "circle")
    with pytest.raises(StationConfigError, match=r"control.follow: orbit.radius_m=40.0 .* allowed"):
        load(config_dir() / "demo.yaml", mode_overrides(_args("--mode", "orbit", "--orbit-radius-m", "40")))
