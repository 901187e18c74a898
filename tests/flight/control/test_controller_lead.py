"""The forward command's lead terms (flight/control/lead.py) as tables: target-speed feed-forward within the envelope, the
catch-up on the vehicle's own speed shortfall (one-sided, sign-keeping, limited), and in closed loop: a steady
target speed held without a range offset, a target that stops without overshoot, a lost target whose lead terms
decay with the rest of the command."""
from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import replace
from itertools import pairwise

import pytest

from flight.control import controller as ctl
from flight.control import lead
from flight.control.follow_config import FollowConfig
from flight.control.frames import body_to_ned
from flight.control.safety import within_limits
from flight.control.types import CameraModel, Observation, VehicleState, VelocityBodyCmd
from flight.sim.harness import project_target, sign_changes, vehicle_state
from flight.sim.vehicle import ARDUPILOT_VEHICLE, PX4_VEHICLE, VehicleParams, VehicleTruth, VelocityTarget
from flight.sim.vehicle import step as vehicle_step

CAM = CameraModel()
CFG = FollowConfig()  # limits: 8 m/s forward, 3 m/s backward


def _own(forward_m_s: float, yaw_deg: float = 0.0) -> VehicleState:
    vn, ve = body_to_ned(forward_m_s, 0.0, yaw_deg)
    return VehicleState(time_s=0.0, ned_velocity_m_s=(vn, ve, 0.0), yaw_deg=yaw_deg)


@pytest.mark.parametrize(
    ("target_vel", "los_deg", "expected"),
    [
        ((5.0, 0.0), 0.0, 5.0),  # moving away along the line of sight
        ((0.0, 5.0), 90.0, 5.0),  # ... in any direction
        ((0.0, 5.0), 0.0, 0.0),  # across the line of sight: nothing forward (the yaw loop's job)
        ((-2.0, 0.0), 0.0, -2.0),  # coming towards us
        ((20.0, 0.0), 0.0, 8.0),  # faster than the envelope: max_forward_m_s
        ((-20.0, 0.0), 0.0, -3.0),  # ... max_backward_m_s
        ((math.nan, math.nan), 0.0, 0.0),  # no track yet
        ((5.0, 0.0), math.nan, 0.0),
    ],
)
def test_feedforward_is_the_targets_speed_along_the_line_of_sight_within_the_envelope(
    target_vel: tuple[float, float], los_deg: float, expected: float
) -> None:
    assert lead.forward_feedforward_m_s(CFG, target_vel, los_deg) == pytest.approx(expected, abs=1e-9)


@pytest.mark.parametrize(
    ("wanted", "own", "target", "expected"),
    [
        (5.0, 4.0, 5.0, 2.0),  # 1 m/s short, gain 2
        (5.0, 5.0, 5.0, 0.0),  # the vehicle flies what it is asked: nothing
        (5.0, 6.0, 5.0, 0.0),  # faster than wanted: never brakes (the PID does)
        (5.0, 0.0, 5.0, 3.0),  # limited: wanted + catch-up <= max_forward_m_s (8)
        (8.0, 2.0, 5.0, 0.0),  # already at the limit
        (-2.0, 0.0, -2.0, -1.0),  # a target coming towards us: the same, with the wanted sign, within 3 m/s back
        (-2.0, -3.0, -2.0, 0.0),
        (0.0, 3.0, 1.0, 0.0),  # nothing wanted: nothing added
        (5.0, math.nan, 5.0, 0.0),  # no velocity telemetry
        # only while the target itself moves that way: a range correction alone is the PID's (issue 27: at engage
        # the vehicle is at rest, so "short" was all of a backward correction, x3 with gain 2)
        (-0.5, 0.0, 0.0, 0.0),  # a still target, the range estimate a little short: no backward jolt
        (-0.5, 0.0, 0.3, 0.0),  # ... nor behind one driving away: against the target's motion it is a correction
        (-0.5, 0.0, 3.0, 0.0),
        (1.0, 0.0, 0.25, 1.0),  # a slow target (below CATCH_UP_FULL_TARGET_M_S = 0.5): half of the wanted speed
        (1.0, 0.0, 0.05, 0.2),  # ... or at least the target's own speed; a still target's noise: ~nothing
        (1.0, 0.5, 3.0, 1.0),  # a target that moves: all of the wanted speed (2 x 0.5 short)
        (1.0, 0.0, math.nan, 0.0),  # no target track yet
    ],
)
def test_catch_up_adds_the_vehicles_shortfall_never_brakes_and_stays_within_limits(
    wanted: float, own: float, target: float, expected: float
) -> None:
    got = lead.catch_up_m_s(CFG, wanted, target, _own(own))
    assert got == pytest.approx(expected, abs=1e-9)
    assert -CFG.limits.max_backward_m_s - 1e-9 <= wanted + got <= CFG.limits.max_forward_m_s + 1e-9
    assert got * wanted >= 0.0  # same sign as the wanted speed: no sign change


def test_catch_up_uses_the_speed_along_the_heading_and_its_gain() -> None:
    assert lead.own_forward_m_s(_own(3.0, yaw_deg=90.0)) == pytest.approx(3.0)
    off = replace(CFG, gains=replace(CFG.gains, catch_up_gain=0.0))
    assert lead.catch_up_m_s(off, 5.0, 5.0, _own(0.0)) == 0.0


def _fly(profile: Callable[[float], float], params: VehicleParams, seconds: float, config: FollowConfig = CFG,
         hidden: tuple[float, float] = (math.inf, math.inf)) -> list[tuple[float, float, VelocityBodyCmd, str]]:
    """Closed loop on a fitted vehicle; the target drives north at profile(t) m/s from 10 m ahead; 30 Hz frames.
    Rows: (time, range, command, phase)."""
    dt, truth, target_n = 0.02, VehicleTruth(armed=True, down_m=-6.0), 10.0

    def obs(t: float) -> Observation:
        box = project_target(truth, (target_n, 0.0), 1.5, 1.8, CAM)
        assert box is not None
        return Observation(box_norm=box, score=0.05 if hidden[0] <= t < hidden[1] else 0.9, capture_time_s=t)

    state = ctl.engage(ctl.initial_state(config), obs(0.0), vehicle_state(truth, params), 0.0, config)
    rows, next_frame = [], 1.0 / 30.0
    for k in range(1, round(seconds / dt) + 1):
        t = k * dt
        target_n += profile(t) * dt
        frame = None
        if t >= next_frame - 1e-9:
            next_frame += 1.0 / 30.0
            frame = obs(t)
        state, cmd, status = ctl.step(state, frame, vehicle_state(truth, params), truth.yaw_deg, CAM, config, t)
        rows.append((t, target_n - truth.north_m, cmd, status.phase))
        vn, ve = body_to_ned(cmd.forward_m_s, cmd.right_m_s, truth.yaw_deg)
        for _ in range(2):
            truth = vehicle_step(truth, VelocityTarget(vn, ve, cmd.down_m_s, cmd.yawspeed_deg_s), params, dt / 2)
    return rows


def _ramp(speed: float, accel: float = 1.0, stop_at: float = math.inf) -> Callable[[float], float]:
    """Speeds up at `accel` to `speed`; from `stop_at` on brakes at the same rate to a stop."""
    return lambda t: max(0.0, min(speed, accel * t, speed - accel * (t - stop_at)))


@pytest.mark.parametrize("params", [PX4_VEHICLE, ARDUPILOT_VEHICLE], ids=["px4", "ardupilot"])
@pytest.mark.parametrize("speed", [1.5, 3.0])
def test_a_steady_target_speed_is_held_without_a_range_offset(params: VehicleParams, speed: float) -> None:
    rows = _fly(_ramp(speed), params, 25.0)
    late = [r for t, r, _, _ in rows if t >= 20.0]
    # PX4's drag would leave a proportional loop ~0.2 x speed / kp behind; with feed-forward and catch-up only the
    # range dead band is left (the PID does nothing inside it)
    band_m = CFG.range_dead_band_frac * CFG.follow_distance_m
    assert max(abs(r - 10.0) for r in late) < band_m + 0.05, (min(late), max(late))
    assert all(within_limits(c, CFG.limits) for _, _, c, _ in rows)


@pytest.mark.parametrize("params", [PX4_VEHICLE, ARDUPILOT_VEHICLE], ids=["px4", "ardupilot"])
def test_a_target_that_stops_is_not_overrun_more_than_without_the_lead_terms(params: VehicleParams) -> None:
    # A car braking at 2 m/s^2 from 5 m/s: within a 3 m/s^2 setpoint slew and the vehicle's lag any follower comes
    # closer than the follow distance; the lead terms must not make that worse (the catch-up never brakes less
    # than the PID: it is 0 once the vehicle is faster than wanted), and every command stays within the limits.
    braking = _ramp(5.0, accel=2.0, stop_at=15.0)
    rows = _fly(braking, params, 30.0)
    plain = _fly(braking, params, 30.0, replace(CFG, gains=replace(CFG.gains, catch_up_gain=0.0,
                                                                    target_filter_tau_s=0.2)))
    closest, closest_plain = (min(r for t, r, _, _ in run if t >= 15.0) for run in (rows, plain))
    assert closest >= closest_plain - 0.05 and closest > 0.6 * CFG.follow_distance_m
    assert abs(rows[-1][1] - 10.0) < 0.5  # and back at the follow distance
    assert all(within_limits(c, CFG.limits) for _, _, c, _ in rows)
    # backs off once after the stop and comes forward again once: no ringing
    assert sign_changes([c.forward_m_s for _, _, c, _ in rows], 0.05) <= 2


def test_a_lost_target_lead_decays_with_the_rest_of_the_command() -> None:
    no_slew = replace(CFG.limits, max_forward_accel_m_s2=30.0, max_slew_dt_s=5.0)  # the decay itself, unslewed
    rows = _fly(_ramp(4.0, accel=2.0), PX4_VEHICLE, 9.0, replace(CFG, limits=no_slew), hidden=(6.0, 20.0))
    held = next(c for t, _, c, p in reversed(rows) if p == ctl.FOLLOWING)
    assert held.forward_m_s > 4.0  # feed-forward and catch-up were in it
    by_phase: dict[str, list[float]] = {}
    for _, _, c, p in rows:
        by_phase.setdefault(p, []).append(c.forward_m_s)
    assert all(f == pytest.approx(held.forward_m_s) for f in by_phase[ctl.COASTING])
    decaying = by_phase[ctl.DECAYING]
    assert all(a >= b for a, b in pairwise(decaying)) and decaying[-1] < 0.2 * held.forward_m_s
    assert all(f == 0.0 for f in by_phase[ctl.LOST_HOVER])
