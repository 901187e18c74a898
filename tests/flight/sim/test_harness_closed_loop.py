"""Closed-loop targets of issue 6 in the harness (simulated time: the whole file runs in a few seconds), the
`followme bench control --json` shape, and proof that the checks can fail."""
from __future__ import annotations

import json
import math
from dataclasses import replace

import pytest

from flight.control.follow_config import FollowConfig
from flight.control.types import CameraModel
from flight.sim.control_bench import bench_main
from flight.sim.harness import (
    SCENARIOS,
    HarnessSetup,
    Scenario,
    project_target,
    run_all,
    run_scenario,
)
from flight.sim.vehicle import VehicleTruth

REQUIRED = ("settling_s", "overshoot_frac", "range_err_frac", "center_err_frac", "sign_changes", "within_limits")


@pytest.fixture(scope="module")
def default_results() -> dict[str, dict]:
    return run_all(FollowConfig())


@pytest.mark.parametrize("name", list(SCENARIOS))
def test_every_scenario_meets_its_targets_with_default_gains(default_results: dict, name: str) -> None:
    metrics = default_results[name]
    failed = [k for k, ok in metrics["checks"].items() if not ok]
    assert metrics["pass"], f"{name} missed {failed}: {metrics}"


def test_issue_targets_explicitly(default_results: dict) -> None:
    yaw = default_results["yaw_step"]
    assert yaw["settling_s"] <= 3.0 and yaw["overshoot_frac"] < 0.10
    for name in ("walk_straight", "walk_circle", "drive_straight", "drive_circle"):
        for variant in (name, f"{name}_lat150_10hz"):
            m = default_results[variant]
            assert m["range_err_frac"] <= 0.15 and m["center_err_frac"] <= 0.10, (variant, m)
            assert m["within_limits"] and m["stable"], (variant, m)
    assert default_results["lost_2s"]["phases"] == [
        "IDLE->FOLLOWING", "FOLLOWING->COASTING", "COASTING->DECAYING", "DECAYING->LOST_HOVER",
        "LOST_HOVER->REACQUIRING", "REACQUIRING->FOLLOWING",
    ]
    assert default_results["lost_2s"]["requested_actions"] == []
    assert default_results["lost_20s"]["phases"][-1] == "LOST_HOVER->LOST_ACTION"
    assert default_results["lost_20s"]["requested_actions"] == ["hold"]


@pytest.mark.parametrize("name", ["yaw_step", "walk_circle", "drive_straight", "drive_circle_lat150_10hz",
                                  "lost_2s", "lost_20s"])
def test_ground_range_mode_meets_the_targets_too(name: str) -> None:
    metrics = run_scenario(SCENARIOS[name], FollowConfig(distance_mode="ground_range")).metrics
    assert metrics["pass"], metrics


def test_checks_can_fail_a_bad_tune() -> None:
    # Much too much yaw gain, no feed-forward, no latency compensation, at 10 Hz with 150 ms latency: it must
    # show up as a failure (oscillation / missed settling), not pass silently.
    bad = FollowConfig.from_dict({
        "latency_compensation": False,
        "gains": {"yaw": {"kp": 9.0, "ki": 2.0}, "yaw_feedforward": 0.0},
    })
    metrics = run_scenario(SCENARIOS["yaw_step_lat150_10hz"], bad).metrics
    assert not metrics["pass"]
    assert metrics["sign_changes"] > run_scenario(SCENARIOS["yaw_step_lat150_10hz"]).metrics["sign_changes"]


def test_checks_can_fail_a_lazy_distance_loop() -> None:
    lazy = FollowConfig.from_dict({"gains": {"distance": {"kp": 0.1, "ki": 0.0}, "distance_feedforward": 0.0}})
    metrics = run_scenario(SCENARIOS["drive_straight"], lazy).metrics
    assert not metrics["checks"]["range_within_15pct_after_5s"]


def test_latency_compensation_helps_at_10hz_150ms() -> None:
    on = run_scenario(SCENARIOS["yaw_step_lat150_10hz"]).metrics
    off = run_scenario(SCENARIOS["yaw_step_lat150_10hz"], FollowConfig(latency_compensation=False)).metrics
    assert on["overshoot_frac"] < 0.10 and on["pass"]
    assert off["overshoot_frac"] > 2 * on["overshoot_frac"]  # without it, each late frame makes it over-turn


def test_projection_centres_a_target_straight_ahead() -> None:
    cam = CameraModel()
    box = project_target(VehicleTruth(armed=True, down_m=-6.0), (10.0, 0.0), 1.7, 0.6, cam)
    assert box is not None
    x, y, w, h = box
    assert x + w / 2 == pytest.approx(0.5) and h > 0
    # the bottom (the feet) sits where the ground-range geometry says: depression atan(6 / 10)
    depression = cam.mount_pitch_down_deg + cam.elevation_below_axis_deg(y + h)
    assert depression == pytest.approx(math.degrees(math.atan2(6.0, 10.0)), abs=0.01)
    assert project_target(VehicleTruth(armed=True, down_m=-6.0, yaw_deg=180.0), (10.0, 0.0), 1.7, 0.6, cam) is None


def test_runs_in_simulated_time_at_the_requested_rates() -> None:
    sc = replace(SCENARIOS["walk_straight"], duration_s=2.0)
    result = run_scenario(sc, setup=HarnessSetup(control_rate_hz=25.0))
    assert len(result.trace) == 51 and result.trace[-1].time_s == pytest.approx(2.0)


def test_bench_json_shape(capsys: pytest.CaptureFixture[str]) -> None:
    args = ["--json", "--scenario", "yaw_step", "--scenario", "lost_2s", "--no-margins"]
    assert bench_main(args) == 0
    data = json.loads(capsys.readouterr().out)
    assert set(data) == {"distance_mode", "vehicles"} and set(data["vehicles"]) == {"px4", "ardupilot"}
    for vehicle in data["vehicles"].values():
        assert set(vehicle["scenarios"]) == {"yaw_step", "lost_2s"} and "margins" not in vehicle
        for metrics in vehicle["scenarios"].values():
            for key in REQUIRED:
                assert key in metrics
            assert isinstance(metrics["within_limits"], bool) and isinstance(metrics["sign_changes"], int)


def test_bench_table_and_strict_exit(capsys: pytest.CaptureFixture[str], tmp_path) -> None:
    assert bench_main(["--scenario", "yaw_step", "--no-margins", "--vehicle", "legacy"]) == 0
    assert "yaw_step" in capsys.readouterr().out
    cfg = tmp_path / "lazy.json"
    cfg.write_text(json.dumps({"gains": {"yaw": {"kp": 0.2, "ki": 0.0}, "yaw_feedforward": 0.0}}))
    assert bench_main(["--scenario", "yaw_step", "--config", str(cfg), "--strict", "--no-margins"]) == 1
    assert "missed: settles_within_3s" in capsys.readouterr().out


def test_custom_scenario() -> None:
    sc = Scenario("slow_walk", "follow", duration_s=12.0, speed_m_s=0.8)
    assert run_scenario(sc).metrics["pass"]


@pytest.mark.parametrize(("mode", "noise"), [("box_height", 0.002), ("ground_range", 0.004)])
@pytest.mark.parametrize("name", ["drive_straight", "walk_circle_lat150_10hz", "drive_circle_lat150_10hz"])
def test_targets_hold_with_box_jitter(mode: str, noise: float, name: str) -> None:
    # Gaussian jitter per box edge, as a fraction of the image (0.002 = 1.3 px at 640 x 360); fixed seed.
    # Box height is the noisier range cue (a 1 px error on a 45 px box is 2 % of range).
    setup = HarnessSetup(box_noise_frac=noise, seed=1)
    metrics = run_scenario(SCENARIOS[name], FollowConfig(distance_mode=mode), setup).metrics
    assert metrics["pass"], metrics


def test_bench_plots(tmp_path) -> None:
    assert bench_main(["--scenario", "lost_2s", "--plot", str(tmp_path / "plots"), "--vehicle", "px4",
                       "--no-margins"]) == 0
    png = tmp_path / "plots" / "px4_lost_2s.png"
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and png.stat().st_size > 10_000
