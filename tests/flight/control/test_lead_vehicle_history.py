"""The kinematic multicopter and the state history: signs, limits, the ground, interpolation across north."""
from __future__ import annotations

import math

import pytest

from flight.control.frames import body_to_ned, ned_to_body
from flight.control.history import StateHistory, wrap_deg, yaw_at
from flight.control.types import VehicleState
from flight.sim.vehicle import VehicleParams, VehicleTruth, VelocityTarget, step


def _fly(target: VelocityTarget, seconds: float, truth: VehicleTruth | None = None) -> VehicleTruth:
    truth = truth or VehicleTruth(armed=True, down_m=-10.0)
    for _ in range(int(seconds / 0.02)):
        truth = step(truth, target, VehicleParams(), 0.02)
    return truth


def test_forward_velocity_moves_along_heading() -> None:
    vn, ve = body_to_ned(2.0, 0.0, 90.0)
    truth = _fly(VelocityTarget(vn_m_s=vn, ve_m_s=ve), 5.0, VehicleTruth(armed=True, down_m=-10.0, yaw_deg=90.0))
    assert truth.east_m > 8.0 and abs(truth.north_m) < 0.1


def test_positive_yaw_rate_turns_clockwise() -> None:
    truth = _fly(VelocityTarget(yaw_rate_deg_s=20.0), 2.0)
    assert 30.0 < truth.yaw_deg < 40.0


def test_limits_and_ground() -> None:
    params = VehicleParams()
    truth = _fly(VelocityTarget(vn_m_s=100.0, vd_m_s=100.0, yaw_rate_deg_s=1e6), 10.0)
    assert math.hypot(truth.vn_m_s, truth.ve_m_s) <= params.max_horizontal_speed_m_s + 1e-6
    assert truth.down_m == 0.0  # it hit the ground and stays there
    assert abs(truth.yaw_rate_deg_s) <= params.max_yaw_rate_deg_s + 1e-6


def test_disarmed_vehicle_does_not_move_and_nan_is_ignored() -> None:
    truth = _fly(VelocityTarget(vn_m_s=5.0), 1.0, VehicleTruth(armed=False))
    assert (truth.north_m, truth.down_m) == (0.0, 0.0)
    truth = _fly(VelocityTarget(vn_m_s=math.nan, yaw_rate_deg_s=math.inf), 1.0)
    assert math.isfinite(truth.north_m) and math.isfinite(truth.yaw_deg)


def test_battery_drains_in_flight() -> None:
    assert _fly(VelocityTarget(), 10.0).battery_frac < 1.0


@pytest.mark.parametrize("yaw", [0.0, 37.0, 181.0, 359.0])
def test_body_ned_round_trip(yaw: float) -> None:
    f, r = ned_to_body(*body_to_ned(1.5, -0.7, yaw), yaw)
    assert f == pytest.approx(1.5) and r == pytest.approx(-0.7)


@pytest.mark.parametrize(("angle", "wrapped"), [(190.0, -170.0), (-190.0, 170.0), (180.0, 180.0), (360.0, 0.0)])
def test_wrap_deg(angle: float, wrapped: float) -> None:
    assert wrap_deg(angle) == pytest.approx(wrapped)


def test_history_interpolates_across_north() -> None:
    history = StateHistory(max_age_s=10.0)
    history.append(VehicleState(time_s=1.0, yaw_deg=350.0))
    history.append(VehicleState(time_s=2.0, yaw_deg=10.0))
    assert history.yaw_at(1.5) == pytest.approx(0.0, abs=1e-9) or history.yaw_at(1.5) == pytest.approx(360.0)
    assert history.yaw_at(0.0) == 350.0 and history.yaw_at(5.0) == 10.0
    assert math.isnan(yaw_at([], 1.0))


def test_history_drops_old_and_out_of_order_samples() -> None:
    history = StateHistory(max_age_s=1.0)
    for t in (0.0, 0.5, 1.0, 1.6):
        history.append(VehicleState(time_s=t, yaw_deg=t))
    history.append(VehicleState(time_s=0.2, yaw_deg=99.0))
    assert [s.time_s for s in history.snapshot()] == [1.0, 1.6]
