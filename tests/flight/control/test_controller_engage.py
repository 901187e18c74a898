"""Engaging without a jolt (issue 27) and saying when the target outruns the vehicle: closed loop in the harness
(simulated time) on the vehicles fitted to PX4 and ArduCopter, and the pieces as tables: the range set-point glide,
the backward lead held back while a new track settles, the outrun episode."""
from __future__ import annotations

import math
from dataclasses import replace
from itertools import pairwise

import pytest

from flight.control import controller as ctl
from flight.control import outrun
from flight.control.follow_config import FollowConfig
from flight.control.safety import within_limits
from flight.control.types import CameraModel, Observation, VehicleState, VelocityBodyCmd
from flight.sim.harness import SCENARIOS, HarnessSetup, Scenario, run_scenario
from flight.sim.vehicle import ARDUPILOT_VEHICLE, PX4_VEHICLE, top_speed_m_s

# the demo's station: ground range, 22 m behind a car, 12 m up
DEMO = FollowConfig.from_dict({"distance_mode": "ground_range", "follow_distance_m": 22.0})
CAR = {"target_height_m": 1.5, "target_width_m": 1.8, "target_depth_m": 4.0}  # seen from behind: 2 m short
TARGETS = {
    "still": Scenario("still", "follow", duration_s=6.0, path="static", **CAR),
    "driving_away_3ms": Scenario("driving_away_3ms", "follow", duration_s=6.0, path="straight", speed_m_s=3.0,
                                 accel_m_s2=2.0, **CAR),
    "driving_away_5ms": replace(SCENARIOS["drive_straight"], duration_s=6.0, **CAR),
}
# what the demo's trackers do after lock-on: nothing (oracle), or a box bottom sinking ~4.5 px of 360 in 1 s (SGDViT)
# or, as SGDViT's box did in a demo run (the box grew 35 -> 44 px in 1.3 s), a bottom sinking 2.5 % of the image
TRACKERS = {"exact": HarnessSetup(altitude_m=12.0), "settling": HarnessSetup(altitude_m=12.0, box_settle_frac=0.012),
            "inflating": HarnessSetup(altitude_m=12.0, box_settle_frac=0.025)}
MAX_BACKWARD_AT_ENGAGE_M_S = 0.3  # the bound over the first 2 s


@pytest.mark.parametrize("vehicle", [PX4_VEHICLE, ARDUPILOT_VEHICLE], ids=["px4", "ardupilot"])
@pytest.mark.parametrize("tracker", list(TRACKERS))
@pytest.mark.parametrize("target", list(TARGETS))
def test_engaging_at_the_follow_distance_never_backs_off(vehicle, tracker: str, target: str) -> None:
    # Before: the ground range reads the car's near edge (2 m short of 22) and the catch-up multiplied the distance
    # PID's backward correction by 1 + catch_up_gain while the vehicle was at rest: -2.3 m/s within 0.8 s (PX4,
    # still car), -1.3 behind one driving away; a settling tracker box read as the car closing in did the same.
    setup = replace(TRACKERS[tracker], vehicle=vehicle)
    result = run_scenario(TARGETS[target], DEMO, setup)
    first = [r for r in result.trace if r.time_s <= 2.0]
    assert min(r.cmd.forward_m_s for r in first) >= -MAX_BACKWARD_AT_ENGAGE_M_S, min(r.cmd.forward_m_s for r in first)
    assert all(within_limits(r.cmd, DEMO.limits) for r in result.trace)
    assert {r.phase for r in result.trace} == {ctl.FOLLOWING}


def test_the_glide_lets_the_shortfall_out_and_then_holds_the_follow_distance() -> None:
    result = run_scenario(replace(TARGETS["still"], duration_s=20.0), DEMO, replace(TRACKERS["exact"],
                                                                                   vehicle=PX4_VEHICLE))
    est = [r.diagnostics.get("range_m") for r in result.trace]
    setpoints = [r.diagnostics.get("range_setpoint_m") for r in result.trace if "range_setpoint_m" in r.diagnostics]
    assert setpoints and setpoints[0] == pytest.approx(20.0, abs=0.1)  # started at the range measured at engage
    assert all(b >= a - 1e-9 for a, b in pairwise(setpoints))  # only outwards, at engage_glide_m_s
    # held at the estimate while the new track settles, then let out
    settle_s = ctl.BACKWARD_LEAD_WAIT_S + ctl.BACKWARD_LEAD_FADE_S
    assert len(setpoints) / 50.0 == pytest.approx(settle_s + 2.0 / DEMO.gains.engage_glide_m_s, rel=0.1)
    assert est[-1] == pytest.approx(22.0, abs=DEMO.range_dead_band_frac * 22.0 + 0.05)  # then the follow distance


def _vehicle(t: float = 0.0) -> VehicleState:
    return VehicleState(time_s=t, ned_position_m=(0.0, 0.0, -12.0), ned_velocity_m_s=(0.0, 0.0, 0.0), yaw_deg=0.0,
                        relative_alt_m=12.0)


def _obs_at_range(range_m: float, t: float) -> Observation:
    """A box whose bottom sits at ground range `range_m` straight ahead (12 m up, 30 deg camera)."""
    cam = CameraModel()
    depression = math.degrees(math.atan2(12.0, range_m))
    y_bottom = 0.5 + math.tan(math.radians(depression - cam.mount_pitch_down_deg)) * cam.fy_px / cam.height_px
    return Observation(box_norm=(0.45, y_bottom - 0.1, 0.1, 0.1), score=0.9, capture_time_s=t)


@pytest.mark.parametrize(
    ("engage_range_m", "glides"),
    [
        (22.0, False),  # at the follow distance: nothing to let out
        (20.0, True),  # a little short (the near edge of a car): glides out
        (17.0, False),  # more than GLIDE_MAX_SHORTFALL_FRAC (20 %) short: backed off from at once, as always
        (26.0, False),  # farther: closed at once (forward, no jolt backwards)
    ],
)
def test_the_glide_starts_only_for_a_small_shortfall(engage_range_m: float, glides: bool) -> None:
    config = replace(DEMO, limits=replace(DEMO.limits, max_forward_accel_m_s2=30.0, max_slew_dt_s=5.0))
    state = ctl.engage(ctl.initial_state(config), _obs_at_range(engage_range_m, 0.0), _vehicle(), 0.0, config)
    state, cmd, status = ctl.step(state, _obs_at_range(engage_range_m, 0.05), _vehicle(0.05), 0.0, CameraModel(),
                                  config, 0.05)
    assert ("range_setpoint_m" in status.diagnostics) == glides
    if engage_range_m < 22.0 and not glides:
        assert cmd.forward_m_s < -1.0
    elif glides:
        assert cmd.forward_m_s == pytest.approx(0.0, abs=1e-9)  # inside the dead band of the set-point


@pytest.mark.parametrize(("range_m", "backs_off"), [(19.0, False), (16.0, True)])
def test_a_settling_track_lets_the_set_point_in_only_within_the_shortfall(range_m: float, backs_off: bool) -> None:
    # 0.5 s after engaging at 22 m the estimate reads closer: 3 m (a box that grew) is let in, 6 m (more than
    # GLIDE_MAX_SHORTFALL_FRAC: a target that really comes closer) is backed off from at once
    config = replace(DEMO, limits=replace(DEMO.limits, max_forward_accel_m_s2=30.0, max_slew_dt_s=5.0))
    state = ctl.engage(ctl.initial_state(config), _obs_at_range(22.0, 0.0), _vehicle(), 0.0, config)

    def tick(state, range_now_m: float, t: float):
        return ctl.step(state, _obs_at_range(range_now_m, t), _vehicle(t), 0.0, CameraModel(), config, t)

    for k in range(1, 11):
        state, cmd, status = tick(state, 22.0 + (range_m - 22.0) * k / 10, 0.05 * k)
    assert ctl._backward_lead_weight(state, 0.5) < 1.0  # still settling
    if backs_off:
        assert cmd.forward_m_s < -1.0
        assert status.diagnostics["range_setpoint_m"] >= 22.0 * (1.0 - ctl.GLIDE_MAX_SHORTFALL_FRAC) - 1e-9
    else:
        assert cmd.forward_m_s == pytest.approx(0.0, abs=1e-9)
        assert status.diagnostics["range_setpoint_m"] == pytest.approx(range_m, abs=1e-6)
    # once settled, the set-point no longer follows the estimate in: a target closing in 1 m more is backed off
    settled_s = ctl.BACKWARD_LEAD_WAIT_S + ctl.BACKWARD_LEAD_FADE_S
    t = 0.5
    while t < settled_s + 0.25:
        t += 0.05
        state, cmd, status = tick(state, range_m, t)
    setpoint = status.diagnostics.get("range_setpoint_m", 22.0)
    for _ in range(5):
        t += 0.05
        state, cmd, status = tick(state, range_m - 1.0, t)
    assert status.diagnostics.get("range_setpoint_m", 22.0) >= setpoint
    assert cmd.forward_m_s < -0.3


def test_no_glide_with_the_glide_off() -> None:
    config = replace(DEMO, gains=replace(DEMO.gains, engage_glide_m_s=0.0))
    state = ctl.engage(ctl.initial_state(config), _obs_at_range(20.0, 0.0), _vehicle(), 0.0, config)
    _, _, status = ctl.step(state, _obs_at_range(20.0, 0.05), _vehicle(0.05), 0.0, CameraModel(), config, 0.05)
    assert "range_setpoint_m" not in status.diagnostics and status.diagnostics["range_err_m"] < -1.5


@pytest.mark.parametrize(
    ("age_s", "weight"),
    [(0.0, 0.0), (ctl.BACKWARD_LEAD_WAIT_S, 0.0), (ctl.BACKWARD_LEAD_WAIT_S + 0.5 * ctl.BACKWARD_LEAD_FADE_S, 0.5),
     (ctl.BACKWARD_LEAD_WAIT_S + ctl.BACKWARD_LEAD_FADE_S, 1.0), (10.0, 1.0), (math.nan, 1.0)],
)
def test_the_backward_lead_waits_for_a_new_track_to_settle(age_s: float, weight: float) -> None:
    state = ctl.ControllerState(track_start_s=0.0)
    assert ctl._backward_lead_weight(state, age_s) == pytest.approx(weight)


def test_estimates_name_the_range_and_the_targets_velocity() -> None:
    assert ctl.estimates(ctl.initial_state(DEMO)) == {"range_est_m": None, "target_vel_ne_m_s": None,
                                                      "target_speed_m_s": None}
    state = ctl.ControllerState(phase=ctl.FOLLOWING, last_range_m=21.5, target_vel_ne_m_s=(3.0, 4.0))
    assert ctl.estimates(state) == {"range_est_m": 21.5, "target_vel_ne_m_s": [3.0, 4.0], "target_speed_m_s": 5.0}


# --- the target outruns the vehicle ---------------------------------------------------------------------------

FAST = Scenario("drive_fast", "follow", duration_s=14.0, path="straight", speed_m_s=7.5, accel_m_s2=2.0,
                target_height_m=1.5, target_width_m=1.8)


def test_a_target_faster_than_the_vehicle_is_reported_once() -> None:
    assert FAST.speed_m_s > top_speed_m_s(PX4_VEHICLE)  # 5.85 m/s: no controller keeps up
    config = replace(FollowConfig(), limits=replace(FollowConfig().limits, geofence_radius_m=None))
    result = run_scenario(FAST, config, HarnessSetup(vehicle=PX4_VEHICLE))
    assert result.metrics["outrun_reported"] == 1
    start = next(r.time_s for r in result.trace if r.outrun)
    assert all(r.outrun for r in result.trace if r.time_s >= start)  # one episode: it stays away
    assert start >= outrun.OUTRUN_S


@pytest.mark.parametrize("vehicle", [PX4_VEHICLE, ARDUPILOT_VEHICLE], ids=["px4", "ardupilot"])
@pytest.mark.parametrize("name", ["drive_straight", "drive_circle", "drive_straight_lat150_10hz", "lost_2s"])
def test_a_target_the_vehicle_catches_up_with_is_not_reported(vehicle, name: str) -> None:
    # PX4 falls 25-38 % behind the 5 m/s drives at full command for a while, but closes in again
    assert run_scenario(SCENARIOS[name], FollowConfig(), HarnessSetup(vehicle=vehicle)).metrics["outrun_reported"] == 0


def _following(range_m: float, cmd_forward_m_s: float, **state: object) -> ctl.ControllerState:
    """Following a target estimated at 6 m/s straight ahead (the vehicle in _vehicle() hovers)."""
    return ctl.ControllerState(phase=ctl.FOLLOWING, last_range_m=range_m, cmd=VelocityBodyCmd(cmd_forward_m_s),
                               los_deg=0.0, target_vel_ne_m_s=(6.0, 0.0), **state)


@pytest.mark.parametrize(
    ("state", "cmd_m_s", "now_s", "outrun", "since_s"),
    [
        (_following(12.0, 8.0), 8.0, 1.0, False, 1.0),  # 20 % long at the full command: a candidate from now
        (_following(12.3, 8.0, outrun_since_s=0.0, outrun_range_m=12.0), 8.0, 2.5, True, 0.0),  # farther: say so
        (_following(12.1, 8.0, outrun_since_s=0.0, outrun_range_m=12.0), 8.0, 2.5, False, 2.5),  # holding: again
        (_following(11.8, 8.0, outrun_since_s=0.0, outrun_range_m=12.0), 8.0, 2.5, False, 2.5),  # closing: again
        (_following(12.0, 8.0, outrun_since_s=0.0, outrun_range_m=12.0), 8.0, 1.0, False, 0.0),  # not yet
        (_following(12.0, 6.0, outrun_since_s=0.0, outrun_range_m=12.0), 6.0, 2.5, False, math.nan),  # not flat out
        (_following(11.0, 8.0, outrun_since_s=0.0, outrun_range_m=11.0), 8.0, 2.5, False, math.nan),  # 10 %: close
        (_following(10.5, 8.0, outrun=True), 8.0, 9.0, False, math.nan),  # back within 10 %: the episode ends
        (_following(11.2, 2.0, outrun=True), 2.0, 9.0, True, math.nan),  # ... not before
        (replace(_following(14.0, 8.0, outrun=True), phase=ctl.COASTING), 8.0, 9.0, False, math.nan),  # lost: ends
        (replace(_following(12.3, 8.0, outrun_since_s=0.0, outrun_range_m=12.0), target_vel_ne_m_s=(0.1, 0.0)),
         8.0, 2.5, False, math.nan),  # the target no faster than the vehicle (it only lags): not outrun
    ],
)
def test_the_outrun_episode(state: ctl.ControllerState, cmd_m_s: float, now_s: float, outrun: bool,
                            since_s: float) -> None:
    config = FollowConfig()  # hold 10 m, max_forward_m_s 8
    new = ctl._outrun_step(state, VelocityBodyCmd(cmd_m_s), _vehicle(now_s), config, now_s)
    assert new.outrun == outrun
    if not outrun:
        assert new.outrun_since_s == pytest.approx(since_s, nan_ok=True)
