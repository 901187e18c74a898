"""Stability margins (flight/sim/margins.py) on known cases, and the closed-loop targets on the vehicles fitted to real
PX4 and ArduCopter traces (simulated time only: no clocks, no sockets)."""
from __future__ import annotations

import json
import math
from dataclasses import replace

import pytest

import flight.sim.margins
from flight.control.follow_config import AUTOPILOT_TUNES, FollowConfig
from flight.control.pid import PidGains
from flight.sim.control_bench import VEHICLES, bench_main, bench_vehicle
from flight.sim.harness import SCENARIOS, HarnessSetup, run_scenario
from flight.sim.margins import (
    OSCILLATION_CROSSINGS,
    Margins,
    crossings,
    first_failure,
    measure,
    oscillates,
    scale_gains,
)
from flight.sim.vehicle import ARDUPILOT_VEHICLE, PX4_VEHICLE, VehicleTruth, VelocityTarget, top_speed_m_s
from flight.sim.vehicle import step as vehicle_step


def _damped(zeta: float, wn: float = 6.0, seconds: float = 10.0, dt: float = 0.01) -> tuple[list[float], list[float]]:
    """Error of a second-order step response, 1 at t = 0."""
    wd = wn * math.sqrt(1.0 - zeta * zeta)
    t = [k * dt for k in range(int(seconds / dt))]
    e = [math.exp(-zeta * wn * x) * (math.cos(wd * x) + zeta * wn / wd * math.sin(wd * x)) for x in t]
    return t, e


def test_crossings_count_only_excursions_beyond_the_band() -> None:
    t, well = _damped(0.7)  # 4.6 % overshoot: inside a 5 % band, no crossing counts
    assert crossings(t, well, 0.05, 0.0) == 0
    t, some = _damped(0.4)  # 25 % overshoot then 6 % back: two crossings, not yet sustained
    assert crossings(t, some, 0.05, 0.0) == 2 < OSCILLATION_CROSSINGS
    t, ringing = _damped(0.05)
    assert crossings(t, ringing, 0.05, 0.0) >= 10
    assert crossings(t, ringing, 0.05, 100.0) == 0  # nothing after from_s


def test_first_failure_finds_a_known_threshold() -> None:
    calls: list[float] = []

    def ok(x: float) -> bool:
        calls.append(x)
        return x < 0.237

    found = first_failure(ok, 0.0, 1.0, 0.04, 0.005)
    assert 0.237 - 0.005 <= found < 0.237
    assert len(calls) < 20  # swept coarsely, then bisected
    assert first_failure(lambda x: True, 0.0, 1.0, 0.04, 0.005) == 1.0  # nothing fails: the sweep's end
    assert first_failure(lambda x: False, 1.0, 10.0, 0.5, 0.05) == 0.5  # the start fails: below the start


def _delayed_integrator_oscillates(gain_1_s: float, delay_s: float) -> bool:
    """x' = -K x(t - T), x = 1 before t = 0: the textbook delayed loop, with this module's criterion."""
    dt = 0.001
    lag = round(delay_s / dt)
    xs = [1.0] * (lag + 1)
    for _ in range(int(20.0 / dt)):
        xs.append(xs[-1] - gain_1_s * xs[-1 - lag] * dt)
    t = [k * dt for k in range(len(xs))]
    return crossings(t, xs, 0.05, 0.0) >= OSCILLATION_CROSSINGS or not math.isfinite(xs[-1])


def test_delay_margin_of_a_delayed_integrator_lies_between_the_known_bounds() -> None:
    # x' = -K x(t - T) never changes sign for K T <= 1/e and is unstable beyond K T = pi / 2; sustained
    # oscillation in the criterion's sense must start in between.
    k = 2.0
    margin = first_failure(lambda d: not _delayed_integrator_oscillates(k, d), 0.0, 2.0, 0.02, 0.002)
    assert 1.0 / (math.e * k) < margin < math.pi / (2.0 * k)


def test_scale_gains_scales_every_pid_gain_and_nothing_else() -> None:
    base = FollowConfig()
    doubled = scale_gains(base, 2.0)
    for name in ("yaw", "distance", "altitude"):
        a: PidGains = getattr(base.gains, name)
        b: PidGains = getattr(doubled.gains, name)
        assert (b.kp, b.ki, b.kd) == pytest.approx((2 * a.kp, 2 * a.ki, 2 * a.kd))
        assert (b.d_filter_tau_s, b.i_limit) == (a.d_filter_tau_s, a.i_limit)
    assert doubled.gains.yaw_feedforward == base.gains.yaw_feedforward and doubled.limits == base.limits


def test_oscillation_criterion_fails_a_hot_tune_and_passes_the_default() -> None:
    sc = replace(SCENARIOS["yaw_step"], latency_s=0.05)
    setup = HarnessSetup(vehicle=ARDUPILOT_VEHICLE)
    assert not oscillates(run_scenario(sc, FollowConfig(), setup), 10.0)
    assert oscillates(run_scenario(sc, scale_gains(FollowConfig(), 3.0), setup), 10.0)
    assert oscillates(run_scenario(sc, FollowConfig(), replace(setup, command_delay_s=0.6)), 10.0)


def test_command_delay_holds_commands_back() -> None:
    sc = replace(SCENARIOS["yaw_step"], duration_s=2.0)
    prompt = run_scenario(sc, setup=HarnessSetup(vehicle=PX4_VEHICLE)).trace
    late = run_scenario(sc, setup=HarnessSetup(vehicle=PX4_VEHICLE, command_delay_s=0.3)).trace
    i = next(k for k, r in enumerate(prompt) if r.time_s >= 1.4)
    assert late[i].bearing_deg == pytest.approx(30.0, abs=0.01)  # 0.4 s after the step it has not turned yet
    assert prompt[i].bearing_deg < 29.0


@pytest.fixture(scope="module")
def fitted() -> dict[str, dict]:
    # as `followme bench control` flies them: each vehicle with its autopilot's tune
    return {v: bench_vehicle(v, FollowConfig.for_autopilot(v, {}), list(SCENARIOS), margins=True)
            for v in ("px4", "ardupilot")}


@pytest.mark.parametrize("vehicle", ["px4", "ardupilot"])
def test_delay_margin_target_on_the_fitted_vehicles(fitted: dict, vehicle: str) -> None:
    # issue 14: at least 100 ms more delay than today's 50 ms capture -> setpoint latency before oscillating
    m = fitted[vehicle]["margins"]
    assert m["base_latency_ms"] == 50.0
    assert m["delay_margin_ms"] >= 100.0, m
    assert m["gain_margin"] >= 1.5, m


@pytest.mark.parametrize("vehicle", ["px4", "ardupilot"])
def test_existing_targets_hold_on_the_fitted_vehicles(fitted: dict, vehicle: str) -> None:
    for name, metrics in fitted[vehicle]["scenarios"].items():
        assert not metrics["target_beyond_vehicle"], name
        if vehicle == "px4" and name.startswith("drive") and name.endswith("_lat150_10hz"):
            continue  # below, separately
        failed = [k for k, ok in metrics["checks"].items() if not ok]
        assert metrics["pass"], f"{vehicle} {name} missed {failed}: {metrics}"


def _bang_range_err_at_5s(slew_m_s2: float, seen_at_s: float = 0.0) -> float:
    """The best any follower can do on the fitted PX4 in drive_straight: the setpoint ramps at `slew_m_s2` from
    `seen_at_s` (0 = the target's start, known in advance) to max_forward_m_s; range error fraction at t = 5 s."""
    sc, top = SCENARIOS["drive_straight"], FollowConfig().limits.max_forward_m_s
    truth, cmd, dt = VehicleTruth(armed=True, down_m=-6.0), 0.0, 0.01
    for i in range(500):
        if (i + 1) * dt > seen_at_s:
            cmd = min(top, cmd + slew_m_s2 * dt)
        truth = vehicle_step(truth, VelocityTarget(vn_m_s=cmd), PX4_VEHICLE, dt)
    t_ramp = sc.speed_m_s / sc.accel_m_s2
    target_n = 10.0 + 0.5 * sc.speed_m_s * t_ramp + sc.speed_m_s * (5.0 - t_ramp)
    return (target_n - truth.north_m) / 10.0 - 1.0


def test_the_default_setpoint_slew_puts_the_5m_s_drives_out_of_reach_on_the_fitted_px4() -> None:
    # The fitted PX4 + SIH (like the real one) flies ~75 % of a velocity step for seconds (drag against a slow
    # integrator): to keep up with a car accelerating at 2 m/s^2 the setpoint must lead by more than the default
    # 3 m/s^2 slew limit lets it. Even a prescient full-slew ramp from t = 0 is 17 % behind at 5 s; at the
    # airframe's own 4.4 m/s^2 (the PX4 tune) 2 %; 6 m/s^2 is ahead.
    assert top_speed_m_s(PX4_VEHICLE) > 5.5  # 5 m/s itself is within its reach
    assert FollowConfig().limits.max_forward_accel_m_s2 == 3.0
    assert AUTOPILOT_TUNES["px4"]["limits"]["max_forward_accel_m_s2"] == PX4_VEHICLE.max_accel_m_s2 == 4.4
    assert _bang_range_err_at_5s(3.0) > 0.15
    assert _bang_range_err_at_5s(4.4) < 0.03
    assert _bang_range_err_at_5s(6.0) < 0.0


def test_the_px4_tune_meets_the_30hz_drive_targets(fitted: dict) -> None:
    # issue 27: drive_straight and drive_circle on PX4 within 10 % after 5 s (untuned: 25 / 23 %), no sign change
    for name in ("drive_straight", "drive_circle"):
        m = fitted["px4"]["scenarios"][name]
        assert m["pass"] and m["range_err_frac"] <= 0.10, (name, m)
        assert m["sign_changes"] == 0 and m["within_limits"], (name, m)


def test_the_150ms_10hz_drives_on_px4_sit_at_what_the_airframe_allows(fitted: dict) -> None:
    # Not met (issue 27 asked <= 15 %): with 150 ms of latency and 10 Hz frames the target's start shows in the
    # track ~0.35 s late, and from there even a prescient ramp at the airframe's 4.4 m/s^2 is 21 % behind at 5 s
    # (0.25 s late: 16 %). The controller is within 1.5 points of that bound and misses nothing else.
    bound = _bang_range_err_at_5s(4.4, seen_at_s=0.35)
    assert bound > 0.15 and _bang_range_err_at_5s(4.4, seen_at_s=0.25) > 0.15
    for name in ("drive_straight_lat150_10hz", "drive_circle_lat150_10hz"):
        m = fitted["px4"]["scenarios"][name]
        assert {k for k, ok in m["checks"].items() if not ok} <= {"range_within_15pct_after_5s"}, (name, m)
        assert m["range_err_frac"] <= bound + 0.015, (name, m, bound)
        assert m["sign_changes"] == 0 and m["within_limits"], (name, m)


def test_without_the_tune_the_px4_drives_miss_and_a_3m_s_target_is_still_followed() -> None:
    plain = bench_vehicle("px4", FollowConfig(), ["drive_straight"], margins=False)["scenarios"]["drive_straight"]
    assert 0.2 < plain["range_err_frac"] <= 0.27, plain  # 25 % before the tune (docs/controller.md)
    for name in ("drive_straight", "drive_circle"):
        fast = replace(SCENARIOS[name], name=f"{name}_3ms", speed_m_s=3.0)
        assert run_scenario(fast, FollowConfig(), HarnessSetup(vehicle=PX4_VEHICLE)).metrics["pass"], name


SLEW_6 = FollowConfig.from_dict({"limits": {"max_forward_accel_m_s2": 6.0}})


@pytest.mark.parametrize("vehicle", ["px4", "ardupilot"])
@pytest.mark.parametrize("name", ["drive_straight", "drive_circle"])
def test_the_5m_s_drives_meet_the_targets_on_both_vehicles_with_a_6m_s2_setpoint_slew(vehicle: str, name: str) -> None:
    m = run_scenario(SCENARIOS[name], SLEW_6, HarnessSetup(vehicle=VEHICLES[vehicle])).metrics
    failed = [k for k, ok in m["checks"].items() if not ok]
    assert m["pass"] and m["sign_changes"] == 0, f"{vehicle} {name} missed {failed}: {m}"


def test_the_old_yaw_gains_missed_the_margin_on_ardupilot() -> None:
    old = FollowConfig.from_dict({"gains": {"yaw": {"kp": 2.2, "ki": 0.05, "kd": 0.12, "d_filter_tau_s": 0.1,
                                                    "i_limit": 5.0}}})
    assert measure(old, HarnessSetup(vehicle=VEHICLES["ardupilot"])).delay_margin_ms < 100.0


def test_bench_prints_the_margins(monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]) -> None:
    seen: list[object] = []

    def fake_measure(config: FollowConfig, setup: HarnessSetup) -> Margins:
        seen.append(setup.vehicle)
        return Margins(base_latency_ms=50.0, delay_margin_ms=123.0, gain_margin=2.5, limiting_delay="yaw_step",
                       limiting_gain="walk_circle")

    monkeypatch.setattr(flight.sim.margins, "measure", fake_measure)
    assert bench_main(["--scenario", "lost_2s"]) == 0
    out = capsys.readouterr().out
    assert out.count("delay +123 ms (yaw_step), gain x2.50 (walk_circle)") == 2
    assert seen == [PX4_VEHICLE, ARDUPILOT_VEHICLE]
    assert bench_main(["--scenario", "lost_2s", "--vehicle", "ardupilot", "--json"]) == 0
    data = json.loads(capsys.readouterr().out)
    assert data["vehicles"]["ardupilot"]["margins"]["delay_margin_ms"] == 123.0
