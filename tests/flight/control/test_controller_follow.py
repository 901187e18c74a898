"""The follow controller as tables: signs, dead bands, modes, limits, latency compensation, the lost-target
sequence, re-acquisition hysteresis, lock-on refusals, the strict config, and a finite-for-anything property."""
from __future__ import annotations

import math
from dataclasses import replace
from itertools import pairwise

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from flight.control import controller as ctl
from flight.control.controller import engage, initial_state, step
from flight.control.follow_config import FollowConfig
from flight.control.safety import within_limits
from flight.control.types import CameraModel, ConfigError, Observation, VehicleState, VelocityBodyCmd

CAM = CameraModel()
# No feed-forward and no slew in the sign tables: one step then shows the PID's direct answer.
BASE = FollowConfig.from_dict({
    "gains": {"yaw_feedforward": 0.0, "distance_feedforward": 0.0},
    "limits": {"max_forward_accel_m_s2": 30.0, "max_lateral_accel_m_s2": 30.0, "max_vertical_accel_m_s2": 30.0,
               "max_yaw_accel_deg_s2": 3600.0, "max_slew_dt_s": 5.0},
})
LOCK_BOX = (0.45, 0.40, 0.10, 0.20)  # centred, 20 % of the image height


def _vehicle(t: float = 0.0, yaw: float = 0.0, alt: float = 10.0) -> VehicleState:
    return VehicleState(time_s=t, ned_position_m=(0.0, 0.0, -alt), ned_velocity_m_s=(0.0, 0.0, 0.0), yaw_deg=yaw,
                        relative_alt_m=alt)


def _obs(box: tuple[float, float, float, float] = LOCK_BOX, score: float = 0.9, t: float = 0.0,
         valid: bool = True) -> Observation:
    return Observation(box_norm=box, score=score, capture_time_s=t, valid=valid)


def _box_at(cx: float = 0.5, h: float = 0.20, bottom: float = 0.60) -> tuple[float, float, float, float]:
    return (cx - 0.05, bottom - h, 0.10, h)


def _engaged(config: FollowConfig = BASE, box: tuple = LOCK_BOX, alt: float = 10.0) -> ctl.ControllerState:
    return engage(initial_state(config), _obs(box), _vehicle(alt=alt), 0.0, config)


def _one_step(box: tuple, config: FollowConfig = BASE, alt: float = 10.0, vehicle_alt: float | None = None,
              lock_box: tuple = LOCK_BOX) -> tuple[VelocityBodyCmd, ctl.ControlStatus]:
    state = _engaged(config, lock_box, alt)
    valt = alt if vehicle_alt is None else vehicle_alt
    _, cmd, status = step(state, _obs(box, t=0.1), _vehicle(0.1, alt=valt), 0.0, CAM, config, 0.1)
    return cmd, status


@pytest.mark.parametrize(
    ("box", "yaw_sign", "forward_sign"),
    [
        # right of centre -> clockwise; left -> counter-clockwise. (The same box height off-axis means a smaller
        # depth along the optical axis for the same size, i.e. a target farther away: forward.)
        (_box_at(cx=0.8), +1, +1),
        (_box_at(cx=0.2), -1, +1),
        (_box_at(cx=0.5), 0, 0),  # centred, same size -> nothing
        (_box_at(h=0.10), 0, +1),  # smaller than at lock-on -> forward
        (_box_at(h=0.30), 0, -1),  # bigger -> backward
        (_box_at(cx=0.8, h=0.10), +1, +1),
    ],
)
def test_signs_box_height_mode(box: tuple, yaw_sign: int, forward_sign: int) -> None:
    cmd, status = _one_step(box)
    assert status.phase == ctl.FOLLOWING
    assert (cmd.yawspeed_deg_s > 0) - (cmd.yawspeed_deg_s < 0) == yaw_sign
    assert (cmd.forward_m_s > 0) - (cmd.forward_m_s < 0) == forward_sign
    assert cmd.right_m_s == 0.0


@pytest.mark.parametrize(
    ("bottom", "forward_sign"),
    [(0.55, +1), (0.95, -1)],  # box bottom higher in the image = farther away
)
def test_signs_ground_range_mode(bottom: float, forward_sign: int) -> None:
    config = replace(BASE, distance_mode="ground_range", follow_distance_m=8.0)  # 0.55 -> 9.3 m, 0.95 -> 4.6 m
    cmd, status = _one_step(_box_at(bottom=bottom), config, alt=6.0)
    assert (cmd.forward_m_s > 0) - (cmd.forward_m_s < 0) == forward_sign
    assert status.diagnostics["range_m"] > 0


def test_ground_range_matches_the_geometry() -> None:
    # bottom at the image centre row: depression = mount pitch (30 deg) -> range = alt / tan(30 deg)
    config = replace(BASE, distance_mode="ground_range")
    _, status = _one_step(_box_at(bottom=0.5, h=0.1), config, alt=6.0)
    assert status.diagnostics["range_m"] == pytest.approx(6.0 / math.tan(math.radians(30.0)), rel=1e-6)


def test_ground_range_above_the_horizon_gives_no_forward() -> None:
    config = replace(BASE, distance_mode="ground_range")
    camera = CameraModel(mount_pitch_down_deg=10.0)  # the box bottom at the top of the image is above the horizon
    state = _engaged(config)
    _, cmd, status = step(state, _obs(_box_at(bottom=0.05, h=0.02), t=0.1), _vehicle(0.1), 0.0, camera, config, 0.1)
    assert status.phase == "FOLLOWING"
    assert cmd.forward_m_s == 0.0 and "range_m" not in status.diagnostics


def test_yaw_only_mode_never_moves_forward() -> None:
    cmd, _ = _one_step(_box_at(cx=0.8, h=0.05), replace(BASE, distance_mode="yaw_only"))
    assert cmd.forward_m_s == 0.0 and cmd.yawspeed_deg_s > 0


def test_configured_target_height_ratio_overrides_lock_on() -> None:
    config = replace(BASE, target_height_ratio=0.40)
    cmd, status = _one_step(_box_at(h=0.20), config)  # same as the lock-on box, but half the configured height
    assert cmd.forward_m_s > 0 and status.diagnostics["size_ratio"] == pytest.approx(0.5)


@pytest.mark.parametrize(
    ("cx", "moves"),
    [(0.5 + 0.004, False), (0.5 - 0.004, False), (0.5 + 0.05, True)],  # 0.004 of the width = 0.4 deg
)
def test_bearing_dead_band(cx: float, moves: bool) -> None:
    config = replace(BASE, gains=replace(BASE.gains, yaw=replace(BASE.gains.yaw, kd=0.0)))
    cmd, status = _one_step(_box_at(cx=cx), config)
    assert abs(status.diagnostics["bearing_err_deg"]) > 0
    assert (cmd.yawspeed_deg_s != 0.0) == moves


@pytest.mark.parametrize(("h", "moves"), [(0.2 * 10 / 10.2, False), (0.2 * 10 / 9.8, False), (0.15, True)])
def test_range_dead_band(h: float, moves: bool) -> None:
    # 2 % range errors sit inside the default 3 % dead band
    config = replace(BASE, gains=replace(BASE.gains, distance=replace(BASE.gains.distance, kd=0.0)))
    cmd, _ = _one_step(_box_at(h=h), config)
    assert (cmd.forward_m_s != 0.0) == moves


@pytest.mark.parametrize(
    ("vehicle_alt", "down_sign"),
    [(8.0, -1), (12.0, +1), (10.0, 0)],  # below the lock-on altitude -> climb (negative down)
)
def test_altitude_hold_at_lock_on(vehicle_alt: float, down_sign: int) -> None:
    cmd, _ = _one_step(LOCK_BOX, alt=10.0, vehicle_alt=vehicle_alt)
    assert (cmd.down_m_s > 0) - (cmd.down_m_s < 0) == down_sign


def test_configured_altitude_is_held_and_clamped_at_lock_on() -> None:
    state = _engaged(replace(BASE, altitude_m=15.0), alt=10.0)
    assert state.ref_alt_m == 15.0
    state = _engaged(BASE, alt=80.0)  # above the 40 m ceiling
    assert state.ref_alt_m == BASE.limits.altitude_ceiling_m


def test_commands_respect_the_limits() -> None:
    cmd, _ = _one_step(_box_at(cx=0.99, h=0.01))  # far right, tiny: everything saturates
    limits = BASE.limits
    assert cmd.yawspeed_deg_s == pytest.approx(limits.max_yaw_rate_deg_s)
    assert 0 < cmd.forward_m_s <= limits.max_forward_m_s
    cmd, _ = _one_step(_box_at(h=0.99, bottom=0.999))  # huge: backs off at the backward limit at most
    assert cmd.forward_m_s == pytest.approx(-limits.max_backward_m_s)


def test_default_slew_limit_applies_to_the_first_command() -> None:
    config = FollowConfig()
    state = engage(initial_state(config), _obs(), _vehicle(), 0.0, config)
    _, cmd, status = step(state, _obs(_box_at(cx=0.9), t=0.02), _vehicle(0.02), 0.0, CAM, config, 0.02)
    assert abs(cmd.yawspeed_deg_s) <= config.limits.max_yaw_accel_deg_s2 * 0.02 + 1e-9
    assert "slew" in status.limited


def test_after_a_hover_told_outside_step_the_slew_limit_starts_from_zero() -> None:
    config = FollowConfig.from_dict({})  # default slew limits
    state = _engaged(config)
    t = 0.0
    for _ in range(40):  # target right of centre: the yaw rate ramps up to its limit
        t += 0.05
        state, cmd, _ = step(state, _obs(_box_at(cx=0.8), t=t), _vehicle(t), 0.0, CAM, config, t)
    assert cmd.yawspeed_deg_s > 20.0
    state = ctl.hovered(state, t + 0.3)  # the app hovered for a video stall
    assert state.cmd == VelocityBodyCmd() and state.phase == ctl.FOLLOWING
    t += 0.35
    _, cmd, status = step(state, _obs(_box_at(cx=0.8), t=t), _vehicle(t), 0.0, CAM, config, t)
    assert 0.0 < cmd.yawspeed_deg_s <= config.limits.max_yaw_accel_deg_s2 * 0.05 + 1e-9 and "slew" in status.limited


def test_latency_compensation_subtracts_the_turn_since_capture() -> None:
    box = _box_at(cx=0.7)  # about 16 deg right when captured
    state = _engaged()
    _, plain, st_plain = step(state, _obs(box, t=0.1), _vehicle(0.2, yaw=0.0), 0.0, CAM, BASE, 0.2)
    # the vehicle has turned 10 deg right since the frame was captured: the target is now only ~6 deg right
    _, comp, st_comp = step(state, _obs(box, t=0.1), _vehicle(0.2, yaw=10.0), 0.0, CAM, BASE, 0.2)
    assert st_comp.diagnostics["bearing_err_deg"] == pytest.approx(st_plain.diagnostics["bearing_err_deg"] - 10.0)
    assert 0 < comp.yawspeed_deg_s < plain.yawspeed_deg_s
    no_comp = replace(BASE, latency_compensation=False)
    _, off, _ = step(_engaged(no_comp), _obs(box, t=0.1), _vehicle(0.2, yaw=10.0), 0.0, CAM, no_comp, 0.2)
    assert off.yawspeed_deg_s == pytest.approx(plain.yawspeed_deg_s)


def test_bearing_is_propagated_between_frames() -> None:
    state = _engaged()
    state, _, s1 = step(state, _obs(_box_at(cx=0.7), t=0.1), _vehicle(0.1, yaw=0.0), 0.0, CAM, BASE, 0.1)
    _, _, s2 = step(state, None, _vehicle(0.12, yaw=4.0), math.nan, CAM, BASE, 0.12)
    assert s2.diagnostics["bearing_err_deg"] == pytest.approx(s1.diagnostics["bearing_err_deg"] - 4.0)


def test_horizontal_bearing_accounts_for_the_camera_tilt() -> None:
    # a point 30 deg right on the ground seen through a 30 deg tilted camera
    from flight.sim.harness import project_target
    from flight.sim.vehicle import VehicleTruth

    truth = VehicleTruth(armed=True, down_m=-6.0)
    a = math.radians(30.0)
    box = project_target(truth, (10 * math.cos(a), 10 * math.sin(a)), 0.0001, 0.0001, CAM)
    assert ctl.horizontal_bearing_deg(CAM, box[0] + box[2] / 2, box[1] + box[3]) == pytest.approx(30.0, abs=0.01)
    assert CAM.bearing_deg(box[0] + box[2] / 2) < 28.0  # the plain column angle would under-steer


# --- lost target ---------------------------------------------------------------------------------------------
LOST_CFG = replace(BASE, lost=replace(BASE.lost, coast_s=0.5, lost_hover_s=1.5, lost_action_s=4.0, action="rtl"))


def _drive(state: ctl.ControllerState, config: FollowConfig, t0: float, t1: float, score: float,
           rate_hz: float = 10.0, box: tuple = _box_at(cx=0.6, h=0.15)) -> tuple[ctl.ControllerState, list]:
    rows = []
    n = round((t1 - t0) * rate_hz)
    for k in range(1, n + 1):
        t = t0 + k / rate_hz
        state, cmd, status = step(state, _obs(box, score=score, t=t), _vehicle(t), 0.0, CAM, config, t)
        rows.append((t, cmd, status))
    return state, rows


def test_lost_sequence_in_order_with_reasons_and_one_action() -> None:
    state, rows = _drive(_engaged(LOST_CFG), LOST_CFG, 0.0, 1.0, 0.9)
    following_cmd = rows[-1][1]
    assert following_cmd.forward_m_s > 0 and following_cmd.yawspeed_deg_s > 0
    state, lost_rows = _drive(state, LOST_CFG, 1.0, 7.0, 0.05)
    transitions = [tr for _, _, s in rows + lost_rows for tr in s.transitions]
    assert [(a, b) for a, b, _ in transitions] == [
        ("IDLE", "FOLLOWING"), ("FOLLOWING", "COASTING"), ("COASTING", "DECAYING"), ("DECAYING", "LOST_HOVER"),
        ("LOST_HOVER", "LOST_ACTION"),
    ]
    assert all(reason for _, _, reason in transitions)
    assert "score 0.05 below threshold 0.30" in transitions[1][2]
    by_phase: dict[str, list] = {}
    for t, cmd, s in lost_rows:
        by_phase.setdefault(s.phase, []).append((t, cmd, s))
    # coasting holds the last command; decaying shrinks it; hover and action are zero
    assert all(c.forward_m_s == pytest.approx(following_cmd.forward_m_s) for _, c, _ in by_phase["COASTING"])
    decay = [c.forward_m_s for _, c, _ in by_phase["DECAYING"]]
    assert all(a > b for a, b in pairwise(decay)) and decay[-1] < following_cmd.forward_m_s
    assert all(c.forward_m_s == 0 and c.yawspeed_deg_s == 0 for _, c, _ in by_phase["LOST_HOVER"])
    assert all(s.lost for _, _, s in by_phase["LOST_HOVER"] + by_phase["LOST_ACTION"])
    actions = [s.requested_action for _, _, s in lost_rows if s.requested_action]
    assert actions == ["rtl"]
    # timings: relative to the last frame that showed the target (t = 1.0)
    first = {s.phase: t for t, _, s in reversed(lost_rows)}
    assert first["COASTING"] == pytest.approx(1.1)
    assert first["DECAYING"] == pytest.approx(1.6)
    assert first["LOST_HOVER"] == pytest.approx(2.6)
    assert first["LOST_ACTION"] == pytest.approx(5.1)
    # the target coming back does not resume: LOST_ACTION is final until the next engage
    state, back = _drive(state, LOST_CFG, 7.0, 8.0, 0.9)
    assert all(s.phase == "LOST_ACTION" and c.is_zero() and s.requested_action is None for _, c, s in back)


def test_staleness_counts_as_lost() -> None:
    state, reasons = _engaged(LOST_CFG), []
    for k in range(1, 40):  # 20 ms ticks and no frame at all after lock-on
        t = k * 0.02
        state, _, status = step(state, None, _vehicle(t), math.nan, CAM, LOST_CFG, t)
        reasons += [r for _, b, r in status.transitions if b == "COASTING"]
    assert status.phase == "DECAYING"  # 0.78 s without a frame: past max_obs_age_s and coast_s
    assert len(reasons) == 1 and "no frame showing the target" in reasons[0]


@pytest.mark.parametrize(
    ("pattern", "reacquired"),
    [
        ([0.9, 0.9, 0.9], True),  # three in a row: back to FOLLOWING
        ([0.9, 0.9], False),  # two are not enough
        ([0.9, 0.9, 0.1, 0.9, 0.9], False),  # a bad frame restarts the count
        ([0.9, 0.9, 0.1, 0.9, 0.9, 0.9], True),
    ],
)
def test_reacquisition_needs_n_consecutive_frames(pattern: list[float], reacquired: bool) -> None:
    state, _ = _drive(_engaged(LOST_CFG), LOST_CFG, 0.0, 0.5, 0.9)
    state, _ = _drive(state, LOST_CFG, 0.5, 1.0, 0.1)  # lost for 0.5 s: coasting
    t = 1.0
    phases = []
    for score in pattern:
        t += 0.1
        state, _, status = step(state, _obs(score=score, t=t), _vehicle(t), 0.0, CAM, LOST_CFG, t)
        phases.append(status.phase)
    assert (phases[-1] == "FOLLOWING") == reacquired
    if not reacquired:
        assert "REACQUIRING" in phases
    else:
        assert state.yaw_pid.integral_term == pytest.approx(0.0, abs=1.0)  # PIDs were reset on re-acquisition


def test_invalid_and_non_finite_frames_count_as_not_seen() -> None:
    for obs in (_obs(valid=False, t=0.1), _obs(box=(math.nan, 0.1, 0.1, 0.1), t=0.1), _obs(score=math.nan, t=0.1),
                _obs(box=(0.4, 0.4, 0.0, 0.2), t=0.1)):
        _, cmd, status = step(_engaged(), obs, _vehicle(0.1), 0.0, CAM, BASE, 0.1)
        assert status.phase == "COASTING", obs
        assert cmd.is_finite()


def test_idle_commands_zero_and_disengage_returns_to_idle() -> None:
    state = initial_state(BASE)
    _, cmd, status = step(state, _obs(_box_at(cx=0.9)), _vehicle(), 0.0, CAM, BASE, 0.0)
    assert cmd.is_zero() and status.phase == "IDLE"
    state = ctl.disengage(_engaged(), "operator stop")
    _, cmd, status = step(state, _obs(_box_at(cx=0.9), t=0.1), _vehicle(0.1), 0.0, CAM, BASE, 0.1)
    assert status.phase == "IDLE" and cmd.is_zero()
    assert ("FOLLOWING", "IDLE", "operator stop") in status.transitions


def test_engage_reports_its_transition_on_the_next_step_only() -> None:
    state = _engaged()
    state, _, s1 = step(state, None, _vehicle(0.02), math.nan, CAM, BASE, 0.02)
    _, _, s2 = step(state, None, _vehicle(0.04), math.nan, CAM, BASE, 0.04)
    assert [(a, b) for a, b, _ in s1.transitions] == [("IDLE", "FOLLOWING")] and s2.transitions == ()


@pytest.mark.parametrize(
    ("obs", "vehicle", "config", "fragment"),
    [
        (_obs(box=(0.4, 0.4, 0.1, 0.0)), _vehicle(), BASE, "empty box"),
        (_obs(box=(math.inf, 0.4, 0.1, 0.1)), _vehicle(), BASE, "non-finite box"),
        (_obs(), VehicleState(time_s=0.0), BASE, "altitude unknown"),
    ],
)
def test_engage_refuses_with_a_reason(obs: Observation, vehicle: VehicleState, config: FollowConfig,
                                      fragment: str) -> None:
    with pytest.raises(ctl.EngageRefused, match=fragment):
        engage(initial_state(config), obs, vehicle, 0.0, config)


def test_engage_without_telemetry_works_with_a_configured_altitude() -> None:
    config = replace(BASE, altitude_m=12.0)
    assert engage(initial_state(config), _obs(), VehicleState(time_s=0.0), 0.0, config).ref_alt_m == 12.0


# --- config ---------------------------------------------------------------------------------------------------
def test_config_round_trip() -> None:
    config = FollowConfig.from_dict({"distance_mode": "ground_range", "follow_distance_m": 12,
                                     "lost": {"action": "land"}, "gains": {"yaw": {"kp": 1.5}}})
    assert config.follow_distance_m == 12.0 and config.lost.action == "land" and config.gains.yaw.kp == 1.5
    assert FollowConfig.from_dict(config.to_dict()) == config
    assert FollowConfig.from_dict({}) == FollowConfig()


@pytest.mark.parametrize(
    ("data", "fragments"),
    [
        ({"folow_distance_m": 10}, ["folow_distance_m", "allowed keys"]),
        ({"gains": {"yaw": {"kq": 1}}}, ["gains.yaw.kq", "allowed keys"]),
        ({"follow_distance_m": 0.5}, ["follow_distance_m=0.5", "1.0..500.0"]),
        ({"distance_mode": "lidar"}, ["distance_mode='lidar'", "box_height"]),
        ({"score_threshold": "high"}, ["score_threshold='high'"]),
        ({"reacquire_frames": 2.5}, ["reacquire_frames=2.5", "integer"]),
        ({"reacquire_frames": 0}, ["reacquire_frames=0", "1..100"]),
        ({"lost": {"coast_s": 3.0, "lost_hover_s": 2.0}}, ["lost.lost_hover_s=2.0", "3.0..600.0"]),
        ({"lost": {"action": "explode"}}, ["lost.action='explode'", "['hold', 'rtl', 'land']"]),
        ({"limits": {"max_yaw_rate_deg_s": 1000}}, ["limits.max_yaw_rate_deg_s=1000", "0.0..360.0"]),
        ({"gains": {"distance": {"kp": -1}}}, ["gains.distance.kp=-1.0", "0.0..1000.0"]),
        ({"altitude_m": 100.0}, ["altitude_m=100.0", "2.0..40.0"]),
        ({"latency_compensation": "yes"}, ["latency_compensation='yes'", "[True, False]"]),
        ({"limits": None}, ["limits=None"]),
        ({"follow_distance_m": math.nan}, ["follow_distance_m=nan"]),
    ],
)
def test_config_errors_name_key_value_and_allowed(data: dict, fragments: list[str]) -> None:
    with pytest.raises(ConfigError) as err:
        FollowConfig.from_dict(data)
    for fragment in fragments:
        assert fragment in str(err.value)


# --- property: finite and within limits for anything -------------------------------------------------------------
anything = st.floats(allow_nan=True, allow_infinity=True, width=64)
unit = st.floats(-0.5, 1.5)
boxes = st.tuples(st.one_of(unit, anything), st.one_of(unit, anything), st.one_of(st.floats(0, 1), anything),
                  st.one_of(st.floats(0, 1), anything))
observations = st.one_of(
    st.none(),
    st.builds(Observation, boxes, st.one_of(st.floats(0, 1), anything), st.one_of(st.floats(0, 100), anything),
              st.booleans()),
)
vehicles = st.builds(
    lambda t, n, e, alt, yaw, vn: VehicleState(time_s=t, ned_position_m=(n, e, -alt), ned_velocity_m_s=(vn, 0.0, 0.0),
                                               yaw_deg=yaw, relative_alt_m=alt),
    anything, st.one_of(st.floats(-200, 200), anything), st.one_of(st.floats(-200, 200), anything),
    st.one_of(st.floats(-5, 60), anything), st.one_of(st.floats(0, 360), anything),
    st.one_of(st.floats(-10, 10), anything),
)


@settings(max_examples=150, deadline=None)
@given(
    mode=st.sampled_from(["box_height", "ground_range", "yaw_only"]),
    inputs=st.lists(st.tuples(observations, vehicles, anything, st.one_of(st.floats(0, 0.5), anything)),
                    min_size=1, max_size=12),
)
def test_property_command_is_finite_and_within_limits(mode: str, inputs: list) -> None:
    config = FollowConfig(distance_mode=mode)
    state = engage(initial_state(config), _obs(), _vehicle(), 0.0, config)
    now = 0.0
    for obs, vehicle, yaw_cap, dt in inputs:
        now = now + dt if math.isfinite(dt) else dt
        state, cmd, status = step(state, obs, vehicle, yaw_cap, CAM, config, now)
        assert within_limits(cmd, config.limits)
        assert status.phase in ctl.PHASES
        assert all(math.isfinite(v) for v in status.diagnostics.values())
        if not math.isfinite(now):
            now = 0.0


# --- target motion estimate (feed-forward) ---------------------------------------------------------------------
def _walker(config: FollowConfig, speed_m_s: float, own_speed_m_s: float, seconds: float,
            jump_at: float | None = None) -> ctl.ControllerState:
    """A target straight ahead moving away at speed_m_s while we fly after it at own_speed_m_s (10 Hz frames)."""
    from flight.sim.harness import project_target
    from flight.sim.vehicle import VehicleTruth

    state = _engaged(config, box=project_target(VehicleTruth(armed=True, down_m=-6.0), (10.0, 0.0), 1.7, 0.6, CAM),
                     alt=6.0)
    for k in range(1, round(seconds * 10) + 1):
        t = k / 10.0
        own_n = own_speed_m_s * t
        target_n = 10.0 + speed_m_s * t + (5.0 if jump_at is not None and t >= jump_at else 0.0)
        truth = VehicleTruth(armed=True, north_m=own_n, down_m=-6.0)
        box = project_target(truth, (target_n, 0.0), 1.7, 0.6, CAM)
        vehicle = VehicleState(time_s=t, ned_position_m=(own_n, 0.0, -6.0), ned_velocity_m_s=(own_speed_m_s, 0, 0),
                               yaw_deg=0.0, relative_alt_m=6.0)
        state, _, _ = step(state, _obs(box, t=t), vehicle, 0.0, CAM, config, t)
    return state


@pytest.mark.parametrize("mode", ["ground_range", "box_height"])
@pytest.mark.parametrize(("target", "own"), [(2.0, 0.0), (2.0, 2.0), (0.0, 1.5)])
def test_target_velocity_estimate_is_the_targets_not_ours(mode: str, target: float, own: float) -> None:
    config = replace(FollowConfig(), distance_mode=mode)
    state = _walker(config, target, own, 4.0)
    vn, ve = state.target_vel_ne_m_s
    assert vn == pytest.approx(target, abs=0.05) and ve == pytest.approx(0.0, abs=0.05)
    # and the range itself is metric in both modes (box_height: given that lock-on was at follow_distance_m)
    assert state.last_range_m == pytest.approx(10.0 + 4.0 * (target - own), rel=0.01)


def test_a_box_jump_does_not_kick_the_velocity_estimate() -> None:
    config = replace(FollowConfig(), distance_mode="ground_range")
    state = _walker(config, 1.0, 0.0, 3.05, jump_at=3.0)  # the fix jumped 5 m on the last frame
    assert state.target_rejects == 1
    assert state.target_vel_ne_m_s[0] == pytest.approx(1.0, abs=0.15)


def test_interrupted_reacquisition_returns_to_the_lost_phase_with_a_reason() -> None:
    state, _ = _drive(_engaged(LOST_CFG), LOST_CFG, 0.0, 0.5, 0.9)
    state, _ = _drive(state, LOST_CFG, 0.5, 2.5, 0.1)  # now LOST_HOVER
    state, _, s1 = step(state, _obs(score=0.9, t=2.6), _vehicle(2.6), 0.0, CAM, LOST_CFG, 2.6)
    state, cmd, s2 = step(state, _obs(score=0.1, t=2.7), _vehicle(2.7), 0.0, CAM, LOST_CFG, 2.7)
    assert [(a, b) for a, b, _ in s1.transitions] == [("LOST_HOVER", "REACQUIRING")]
    why = "re-acquisition interrupted: score 0.10 below threshold 0.30"
    assert s2.transitions == (("REACQUIRING", "LOST_HOVER", why),)
    assert cmd.forward_m_s == 0.0 and cmd.yawspeed_deg_s == 0.0


def test_a_long_gap_reports_every_phase_in_order() -> None:
    state = _engaged(LOST_CFG)
    state, _, status = step(state, _obs(score=0.1, t=30.0), _vehicle(30.0), 0.0, CAM, LOST_CFG, 30.0)
    assert [b for _, b, _ in status.transitions] == ["FOLLOWING", "COASTING", "DECAYING", "LOST_HOVER", "LOST_ACTION"]
    assert status.requested_action == "rtl" and status.phase == "LOST_ACTION"


def test_the_lost_action_is_requested_even_while_reacquiring() -> None:
    config = replace(LOST_CFG, reacquire_frames=50)
    state, _ = _drive(_engaged(config), config, 0.0, 0.5, 0.9)
    state, _ = _drive(state, config, 0.5, 2.0, 0.1)
    state, rows = _drive(state, config, 2.0, 6.0, 0.9)  # seen again, but 50 frames are needed
    actions = [s.requested_action for _, _, s in rows if s.requested_action]
    assert actions == ["rtl"] and rows[-1][2].phase == "LOST_ACTION"


def test_geofence_acts_through_the_controller() -> None:
    state = _engaged()
    outside = VehicleState(time_s=0.1, ned_position_m=(150.0, 0.0, -10.0), ned_velocity_m_s=(0.0, 0.0, 0.0),
                           yaw_deg=0.0, relative_alt_m=10.0)  # facing away from home
    _, cmd, status = step(state, _obs(_box_at(cx=0.7, h=0.1), t=0.1), outside, 0.0, CAM, BASE, 0.1)
    assert cmd.forward_m_s == 0.0 and cmd.yawspeed_deg_s > 0  # may still turn, may not fly farther out
    assert "geofence" in status.limited


def test_state_is_an_immutable_value() -> None:
    state = _engaged()
    with pytest.raises(AttributeError):
        state.phase = "IDLE"  # type: ignore[misc]
    a = step(state, _obs(_box_at(cx=0.7), t=0.1), _vehicle(0.1), 0.0, CAM, BASE, 0.1)
    b = step(state, _obs(_box_at(cx=0.7), t=0.1), _vehicle(0.1), 0.0, CAM, BASE, 0.1)
    assert a[0] == b[0] and a[1] == b[1]  # same inputs, same outputs: replayable
