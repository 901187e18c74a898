"""Orbit mode as tables: the circle's feed-forward (lateral speed and yaw rate, signs), the range held at the
radius, the centring correction on top of the orbit rate, refusals of an orbit beyond the lateral limit, the
lost-target sequence and the envelope unchanged, and closed loops in the pure harness (still and moving target)."""
from __future__ import annotations

import math
from dataclasses import replace
from itertools import pairwise

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from flight.control import controller as ctl
from flight.control.controller import engage, initial_state, step
from flight.control.follow_config import FollowConfig, OrbitConfig
from flight.control.safety import within_limits
from flight.control.types import CameraModel, ConfigError, Observation, VehicleState
from flight.sim.harness import HarnessSetup, Scenario, run_scenario
from flight.sim.vehicle import ARDUPILOT_VEHICLE, PX4_VEHICLE, VehicleParams

CAM = CameraModel()
NO_SLEW = {"max_forward_accel_m_s2": 30.0, "max_lateral_accel_m_s2": 30.0, "max_vertical_accel_m_s2": 30.0,
           "max_yaw_accel_deg_s2": 3600.0, "max_slew_dt_s": 5.0}
# ground range: a box whose bottom sits on the image centre row is alt / tan(30 deg) = 10.39 m away at 6 m
ALT = 6.0
AT_CENTRE_ROW = (0.45, 0.40, 0.10, 0.10)
RANGE_M = ALT / math.tan(math.radians(30.0))


def _orbit(radius_m: float = RANGE_M, rate_deg_s: float = 10.0, slew: bool = False, **extra: object) -> FollowConfig:
    return FollowConfig.from_dict({
        "mode": "orbit", "distance_mode": "ground_range", "orbit": {"radius_m": radius_m, "rate_deg_s": rate_deg_s},
        "gains": {"yaw_feedforward": 0.0, "distance_feedforward": 0.0}, "limits": {} if slew else NO_SLEW, **extra,
    })


def _vehicle(t: float = 0.0, yaw: float = 0.0) -> VehicleState:
    """Velocity unknown: the orbit's speed loop (tested on its own below) then leaves the feed-forward alone."""
    return VehicleState(time_s=t, ned_position_m=(0.0, 0.0, -ALT), ned_velocity_m_s=(math.nan, math.nan, 0.0),
                        yaw_deg=yaw, relative_alt_m=ALT)


def _obs(box: tuple = AT_CENTRE_ROW, t: float = 0.0, score: float = 0.9) -> Observation:
    return Observation(box_norm=box, score=score, capture_time_s=t)


def _first_step(config: FollowConfig, box: tuple = AT_CENTRE_ROW):
    state = engage(initial_state(config), _obs(), _vehicle(), 0.0, config)
    return step(state, _obs(box, t=0.1), _vehicle(0.1), 0.0, CAM, config, 0.1)


@pytest.mark.parametrize(
    ("rate_deg_s", "right_m_s", "yaw_deg_s"),
    [
        # + clockwise seen from above: facing the target, the vehicle flies to its left and turns right
        (10.0, -math.radians(10.0) * RANGE_M, 10.0),
        (-10.0, math.radians(10.0) * RANGE_M, -10.0),
        (0.0, 0.0, 0.0),  # no rate: hold the radius, facing the target
    ],
)
def test_the_circle_feed_forward_is_lateral_speed_and_yaw_rate(rate_deg_s: float, right_m_s: float,
                                                             yaw_deg_s: float) -> None:
    _, cmd, status = _first_step(_orbit(rate_deg_s=rate_deg_s))
    assert status.phase == ctl.FOLLOWING
    assert cmd.right_m_s == pytest.approx(right_m_s, abs=1e-9)
    assert cmd.yawspeed_deg_s == pytest.approx(yaw_deg_s, abs=1e-9)  # the target is centred: no correction
    assert cmd.forward_m_s == pytest.approx(0.0, abs=1e-9)  # at the radius: no radial motion


def test_orbit_speed_is_rate_times_radius() -> None:
    # the case: 15 m at 10 deg/s is 2.62 m/s, inside the default 3 m/s lateral limit
    assert OrbitConfig(radius_m=15.0, rate_deg_s=10.0).right_m_s == pytest.approx(-2.618, abs=1e-3)


@pytest.mark.parametrize(
    ("radius_m", "forward_sign"),
    [(RANGE_M * 1.5, -1), (RANGE_M / 1.5, +1), (RANGE_M, 0)],  # the radius is the range to hold
)
def test_the_distance_loop_holds_the_radius(radius_m: float, forward_sign: int) -> None:
    config = _orbit(radius_m=radius_m, rate_deg_s=5.0, follow_distance_m=RANGE_M)  # follow distance plays no part
    _, cmd, status = _first_step(config)
    assert (cmd.forward_m_s > 0) - (cmd.forward_m_s < 0) == forward_sign
    assert status.diagnostics["range_err_m"] == pytest.approx(RANGE_M - radius_m, rel=1e-6)


@pytest.mark.parametrize(("cx", "more"), [(0.7, True), (0.3, False)])
def test_the_centring_correction_adds_to_the_orbit_rate(cx: float, more: bool) -> None:
    _, cmd, _ = _first_step(_orbit(rate_deg_s=10.0), box=(cx - 0.05, 0.40, 0.10, 0.10))
    assert (cmd.yawspeed_deg_s > 10.0) == more and cmd.yawspeed_deg_s != 10.0


@pytest.mark.parametrize(
    ("data", "fragments"),
    [
        ({"mode": "orbit", "orbit": {"radius_m": 30.0, "rate_deg_s": 10.0}},
         ["orbit.radius_m=30.0", "orbit.rate_deg_s=10.0", "5.24 m/s", "limits.max_lateral_m_s=3", "<= 17.2"]),
        ({"mode": "orbit", "orbit": {"radius_m": 15.0, "rate_deg_s": -10.0}, "limits": {"max_lateral_m_s": 2.0}},
         ["orbit.radius_m=15.0", "orbit.rate_deg_s=-10.0", "2.62 m/s", "max_lateral_m_s=2"]),
        ({"mode": "orbit", "orbit": {"radius_m": 2.0, "rate_deg_s": 30.0}, "limits": {"max_yaw_rate_deg_s": 20.0}},
         ["orbit.rate_deg_s=30.0", "-20..20", "max_yaw_rate_deg_s"]),
        ({"mode": "orbit", "distance_mode": "yaw_only"}, ["distance_mode='yaw_only'", "box_height", "ground_range"]),
        ({"mode": "circle"}, ["mode='circle'", "'follow', 'orbit'"]),
        ({"orbit": {"radius_m": 0.5}}, ["orbit.radius_m=0.5", "2.0..500.0"]),
        ({"orbit": {"rate_deg_s": 120}}, ["orbit.rate_deg_s=120", "-90.0..90.0"]),
        ({"orbit": {"speed": 1}}, ["orbit.speed", "radius_m, rate_deg_s, target_feedforward"]),
    ],
)
def test_an_orbit_the_limits_do_not_allow_is_refused_by_name(data: dict, fragments: list[str]) -> None:
    with pytest.raises(ConfigError) as info:
        FollowConfig.from_dict(data)
    for fragment in fragments:
        assert fragment in str(info.value), (fragment, str(info.value))


def test_a_follow_mode_config_does_not_check_the_unused_orbit() -> None:
    config = FollowConfig.from_dict({"orbit": {"radius_m": 30.0}})  # 5.2 m/s if it ever orbited
    assert config.mode == "follow" and config.hold_distance_m == config.follow_distance_m
    with pytest.raises(ConfigError, match="orbit.radius_m=30.0"):
        replace(config, mode="orbit")  # switching it to orbit is where it is refused


def test_engage_refuses_an_orbit_beyond_the_lateral_limit() -> None:
    config = _orbit(radius_m=15.0)
    object.__setattr__(config.orbit, "radius_m", 40.0)  # a config that escaped validation
    with pytest.raises(ctl.EngageRefused, match=r"cannot lock on: orbit.radius_m=40.0 .* allowed"):
        engage(initial_state(config), _obs(), _vehicle(), 0.0, config)


def test_follow_mode_never_flies_sideways_and_round_trips_the_orbit() -> None:
    config = replace(_orbit(), mode="follow")
    _, cmd, _ = _first_step(config)
    assert cmd.right_m_s == 0.0
    orbit = _orbit(radius_m=12.0, rate_deg_s=-7.5)
    assert FollowConfig.from_dict(orbit.to_dict()) == orbit and orbit.to_dict()["orbit"]["rate_deg_s"] == -7.5


@pytest.mark.parametrize(
    ("lost_for_s", "phase", "scale"),
    [(0.3, ctl.COASTING, 1.0), (1.0, ctl.DECAYING, 0.5), (1.4, ctl.DECAYING, 0.1), (2.0, ctl.LOST_HOVER, 0.0)],
)
def test_a_lost_target_coasts_then_decays_the_orbit_then_hovers(lost_for_s: float, phase: str, scale: float) -> None:
    config = _orbit()  # coast 0.5 s, decay to 1.5 s (the follow defaults)
    state, held, _ = _first_step(config)
    t = 0.1
    while t < 0.1 + lost_for_s - 1e-9:  # no frame showing the target (scores below the threshold)
        t = round(t + 0.05, 6)
        state, cmd, status = step(state, _obs(t=t, score=0.05), _vehicle(t), 0.0, CAM, config, t)
    assert status.phase == phase
    assert cmd.right_m_s == pytest.approx(held.right_m_s * scale, abs=0.03)
    assert cmd.yawspeed_deg_s == pytest.approx(held.yawspeed_deg_s * scale, abs=0.15)


def test_stale_observations_stop_the_orbit_like_follow() -> None:
    config = _orbit()
    state, _, _ = _first_step(config)
    for t in (0.3, 0.7, 2.5):  # no new frame at all since 0.1 s
        state, cmd, status = step(state, None, _vehicle(t), 0.0, CAM, config, t)
    assert status.phase == ctl.LOST_HOVER and cmd.right_m_s == 0.0 and cmd.yawspeed_deg_s == 0.0


def test_the_orbit_ramps_in_within_the_slew_limits() -> None:
    config = _orbit(radius_m=15.0, slew=True)
    lim = config.limits
    state = engage(initial_state(config), _obs(), _vehicle(), 0.0, config)
    previous = None
    for k in range(1, 40):
        t = k * 0.05
        state, cmd, _ = step(state, _obs(t=t), _vehicle(t), 0.0, CAM, config, t)
        before = previous or ctl.ZERO_CMD
        assert abs(cmd.right_m_s - before.right_m_s) <= lim.max_lateral_accel_m_s2 * 0.05 + 1e-9
        assert abs(cmd.yawspeed_deg_s - before.yawspeed_deg_s) <= lim.max_yaw_accel_deg_s2 * 0.05 + 1e-9
        previous = cmd
    assert previous.right_m_s == pytest.approx(config.orbit.right_m_s)  # reached the circle's speed


def _steps(config: FollowConfig, n: int, box: tuple = AT_CENTRE_ROW, right_m_s: float = math.nan):
    """n steps of 0.05 s on the same box; the vehicle reports `right_m_s` of body-right velocity (heading 0)."""
    state = engage(initial_state(config), _obs(), _vehicle(), 0.0, config)
    cmds = []
    for k in range(1, n + 1):
        t = k * 0.05
        vehicle = replace(_vehicle(t), ned_velocity_m_s=(0.0, right_m_s, 0.0))
        state, cmd, _ = step(state, _obs(box, t=t), vehicle, 0.0, CAM, config, t)
        cmds.append(cmd)
    return cmds


@pytest.mark.parametrize(
    ("flown_frac", "grows"),
    [(0.8, True), (1.0, False), (math.nan, False)],  # 80 %: drag; nan: no velocity telemetry (no correction)
)
def test_the_speed_loop_makes_up_what_the_vehicle_does_not_fly(flown_frac: float, grows: bool) -> None:
    config = _orbit(radius_m=10.0, rate_deg_s=-10.0)  # anticlockwise: right_m_s = +1.75
    want = config.orbit.right_m_s
    cmds = _steps(config, 40, right_m_s=want * flown_frac)
    assert (cmds[-1].right_m_s > want + 0.05) == grows
    assert all(abs(c.right_m_s) <= config.limits.max_lateral_m_s for c in cmds)
    assert cmds[-1].right_m_s <= want + config.orbit.speed_i_limit_m_s + 1e-9


@pytest.mark.parametrize(("radius_ki", "grows"), [(0.15, True), (0.0, False)])
def test_the_radius_integral_removes_a_standing_range_error(radius_ki: float, grows: bool) -> None:
    config = _orbit(radius_m=RANGE_M / 1.2, rate_deg_s=5.0)
    config = replace(config, orbit=replace(config.orbit, radius_ki=radius_ki))
    cmds = _steps(config, 40)  # the range stays 20 % long
    assert cmds[0].forward_m_s > 0 and (cmds[-1].forward_m_s > cmds[0].forward_m_s + 0.1) == grows


@pytest.mark.parametrize(("depth_m", "range_m"), [(0.0, RANGE_M), (4.0, RANGE_M + 2.0)])
def test_target_depth_moves_the_ground_range_to_the_targets_centre(depth_m: float, range_m: float) -> None:
    _, _, status = _first_step(replace(_orbit(), target_depth_m=depth_m))
    assert status.diagnostics["range_m"] == pytest.approx(range_m, rel=1e-6)


@settings(max_examples=150, deadline=None)
@given(st.lists(st.tuples(st.floats(-2, 3) | st.just(math.nan), st.floats(-2, 3), st.floats(0, 1),
                          st.floats(-1e6, 1e6) | st.sampled_from([math.nan, math.inf])), min_size=1, max_size=12),
       st.floats(-17.0, 17.0))
def test_property_orbit_commands_are_finite_and_within_limits(inputs: list, rate: float) -> None:
    config = _orbit(radius_m=10.0, rate_deg_s=rate, slew=True)
    state = engage(initial_state(config), _obs(), _vehicle(), 0.0, config)
    for k, (x, y, score, yaw) in enumerate(inputs, start=1):
        t = 0.05 * k
        state, cmd, _ = step(state, _obs((x, y, 0.1, 0.1), t=t, score=score), _vehicle(t, yaw=yaw), yaw, CAM,
                             config, t)
        assert within_limits(cmd, config.limits)


@pytest.mark.parametrize(
    ("path", "speed_m_s", "rate_deg_s", "start_m", "vehicle"),
    [
        ("static", 0.0, 10.0, 22.0, VehicleParams()),  # the orbit, entered from farther out
        ("static", 0.0, -10.0, 15.0, VehicleParams()),  # anticlockwise, from on the circle
        ("straight", 1.5, 10.0, 15.0, VehicleParams()),  # a walking target: the circle moves with it
        ("circle", 1.5, 10.0, 15.0, VehicleParams()),
        # the vehicles fitted to PX4 (drag, integrator in NED: drifts outwards) and ArduCopter
        ("static", 0.0, 10.0, 22.0, PX4_VEHICLE),
        ("static", 0.0, -10.0, 15.0, ARDUPILOT_VEHICLE),
    ],
    ids=["still", "still-anticlockwise", "walking-straight", "walking-circle", "still-px4", "still-ardupilot"],
)
def test_closed_loop_orbit_keeps_the_radius_and_the_target_centred(path: str, speed_m_s: float, rate_deg_s: float,
                                                                   start_m: float, vehicle: VehicleParams) -> None:
    config = FollowConfig.from_dict({
        "mode": "orbit", "distance_mode": "ground_range", "follow_distance_m": start_m,  # the harness starts there
        "orbit": {"radius_m": 15.0, "rate_deg_s": rate_deg_s}, "limits": {"geofence_radius_m": None}})
    scenario = Scenario("orbit", "follow", duration_s=40.0, path=path, speed_m_s=speed_m_s, circle_radius_m=30.0)
    result = run_scenario(scenario, config, HarnessSetup(altitude_m=9.0, control_rate_hz=20.0, vehicle=vehicle))
    steady = [r for r in result.trace if r.time_s >= 10.0]
    assert {r.phase for r in result.trace} == {ctl.FOLLOWING}
    assert max(abs(r.range_m - 15.0) / 15.0 for r in steady) <= 0.10
    assert all(abs(r.center_err_frac) <= 0.15 for r in result.trace)
    assert all(within_limits(r.cmd, config.limits) for r in result.trace)


def _orbit_rate_flown(vehicle: VehicleParams, autopilot: str | None = None) -> tuple[float, list]:
    """The README's orbit (15 m, 10 deg/s, 10 m up, from 22 m out) in the harness: the vehicle's measured angular
    speed around the target after a 10 s entry (deg/s, the slope of its azimuth), and the steady rows."""
    config = FollowConfig.for_autopilot(autopilot, {
        "mode": "orbit", "distance_mode": "ground_range", "follow_distance_m": 22.0,
        "orbit": {"radius_m": 15.0, "rate_deg_s": 10.0}, "limits": {"geofence_radius_m": None}})
    result = run_scenario(Scenario("orbit", "follow", duration_s=50.0, path="static"), config,
                          HarnessSetup(altitude_m=10.0, control_rate_hz=20.0, vehicle=vehicle))
    steady = [r for r in result.trace if r.time_s >= 10.0]
    azimuth = [math.atan2(r.vehicle_ne_m[1], r.vehicle_ne_m[0] - 22.0) for r in steady]
    turned = sum((b - a + math.pi) % (2.0 * math.pi) - math.pi for a, b in pairwise(azimuth))
    return math.degrees(turned / (steady[-1].time_s - steady[0].time_s)), steady


@pytest.mark.parametrize(("vehicle", "autopilot"), [(VehicleParams(), None), (ARDUPILOT_VEHICLE, "ardupilot"),
                                                   (PX4_VEHICLE, "px4")], ids=["legacy", "ardupilot", "px4"])
def test_the_orbit_flies_the_rate_asked(vehicle: VehicleParams, autopilot: str | None) -> None:
    # each fitted vehicle with its autopilot's tune, as the app flies it (PX4: 10.4 deg/s, lateral limit 4 m/s)
    rate, steady = _orbit_rate_flown(vehicle, autopilot)
    assert rate == pytest.approx(10.0, rel=0.05)
    limit = FollowConfig.for_autopilot(autopilot, {}).limits.max_lateral_m_s
    assert all(abs(r.cmd.right_m_s) <= limit + 1e-9 for r in steady)


def test_on_the_fitted_px4_the_plain_3m_s_lateral_limit_sets_the_orbit_rate() -> None:
    # why PX4's tune raises the lateral limit: PX4's velocity loop flies ~73 % of a lateral setpoint that turns
    # with the heading (integrator kept in NED, drag), so 15 m x 10 deg/s = 2.62 m/s needs ~3.6 m/s of command;
    # the plain 3 m/s limit holds it at ~2.4 m/s, 8.8 deg/s. The speed loop is pinned at the limit, never beyond.
    rate, steady = _orbit_rate_flown(PX4_VEHICLE)
    assert 8.5 <= rate < 9.5
    assert sum(r.cmd.right_m_s <= -3.0 + 1e-6 for r in steady) / len(steady) > 0.9
    assert all(abs(r.cmd.right_m_s) <= 3.0 + 1e-9 for r in steady)
