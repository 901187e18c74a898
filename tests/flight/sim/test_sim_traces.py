"""The simulated vehicle against recorded real autopilots (../shared/reference/autopilot_traces): each trace's
setpoint schedule replayed through the simulator in lock-step, compared step by step (issue 14 tolerances:
distance within 10 %, rise times within 20 %, heading after each yaw step within 5 deg), and what each
autopilot does when the setpoints stop; and that the fitted PX4 still reaches a 5 m/s command given time."""
from __future__ import annotations

import pytest

from conftest import shared_path
from flight.sim import traces
from flight.sim.vehicle import (
    ARDUPILOT_VEHICLE,
    PX4_VEHICLE,
    VehicleTruth,
    VelocityTarget,
    step,
    top_speed_m_s,
)

# The one figure no physically consistent vehicle meets: PX4 run A's right step covers 4.24 m in 4 s, 30 % less
# than its forward step's first 4 s (6.08 m), although the truth's normalised responses agree within 5-10 %. The
# estimator put the truth in motion before the step (-0.21 m/s right, 0.40 m/s forward, decaying: see the traces'
# README on EKF wander), worth ~0.8 m. docs/sim_autopilot.md shows the figures; it must stay within this bound.
PX4_ESTIMATOR_DRIFT_OFF = {("right2", "distance_on_m")}
ESTIMATOR_DRIFT_BOUND_FRAC = 0.20


@pytest.fixture(scope="module")
def pair(request):
    autopilot = request.param
    real = traces.load_trace(shared_path("reference/autopilot_traces") / traces.TRACE_FILES[autopilot])
    return autopilot, real, traces.replay(autopilot)


@pytest.mark.shared
@pytest.mark.parametrize("pair", ["px4", "ardupilot"], indirect=True)
def test_replayed_schedule_matches_the_real_steps(pair) -> None:
    autopilot, real, sim = pair
    checks = traces.compare(real, sim)
    assert len(checks) >= 29
    known = PX4_ESTIMATOR_DRIFT_OFF if autopilot == "px4" else set()
    off = [c for c in checks if not c.ok and (c.step, c.figure) not in known]
    assert not off, "\n".join(f"{c.step} {c.figure}: real {c.real:.2f} sim {c.sim:.2f} ({c.tolerance})" for c in off)
    for c in checks:
        if (c.step, c.figure) in known:
            assert abs(c.sim - c.real) <= ESTIMATOR_DRIFT_BOUND_FRAC * abs(c.real), c


@pytest.mark.shared
@pytest.mark.parametrize("pair", ["px4"], indirect=True)
def test_px4_steady_state_and_offboard_loss(pair) -> None:
    _, _, sim = pair
    fwd2 = traces.step_metrics(sim, traces.STEPS[0])
    assert 0.78 <= fwd2["steady"] / 2.0 <= 0.88  # drag against a slow integrator, as PX4 + SIH
    fwd5 = traces.step_metrics(sim, traces.STEPS[1])
    assert 0.78 <= fwd5["steady"] / 5.0 <= 0.86  # real 0.80 (run A) / 0.83 (run B)
    stale = traces.stale_metrics(sim)
    assert stale["modes"] == ["OFFBOARD", "AUTO.RTL"]  # offboard loss -> Return, no hold phase
    assert 7.0 <= stale["climb_m"] <= 11.0  # real: 9.1 m by +6 s
    assert 2.5 <= stale["distance_m"] <= 5.0  # real: 3.7 m
    # the estimator's vertical velocity is biased: reported climb rate below the true one
    up1 = (sim["t_s"] >= 42.0) & (sim["t_s"] < 45.0)
    assert 0.7 <= sim["up_m_s"][up1].max() < 1.0


@pytest.mark.shared
@pytest.mark.parametrize("pair", ["ardupilot"], indirect=True)
def test_ardupilot_yaw_cap_overshoot_and_guided_timeout(pair) -> None:
    _, real, sim = pair
    yaw30 = traces.step_metrics(sim, traces.STEPS[3])
    assert 15.0 <= yaw30["overshoot_pct"] <= 30.0  # real 22.7 %
    yaw90 = traces.step_metrics(sim, traces.STEPS[4])
    assert 57.0 <= yaw90["steady"] <= 63.0  # ATC_SLEW_YAW caps GUIDED at 60 deg/s
    stale = traces.stale_metrics(sim)
    assert stale["modes"] == ["GUIDED"]  # flies on, brakes, never leaves GUIDED
    assert 3.5 <= stale["below_0_2_m_s_after_s"] <= 5.0  # real 4.35 s: 3 s GUID_TIMEOUT, then brake
    real_stale = traces.stale_metrics(real)
    assert abs(stale["distance_m"] - real_stale["distance_m"]) <= 0.1 * real_stale["distance_m"]


def _speed_after(params, vn_m_s: float, ve_m_s: float, seconds: float) -> float:
    truth = VehicleTruth(armed=True, down_m=-10.0)
    for _ in range(round(seconds / 0.01)):
        truth = step(truth, VelocityTarget(vn_m_s=vn_m_s, ve_m_s=ve_m_s), params, 0.01)
    return (truth.vn_m_s ** 2 + truth.ve_m_s ** 2) ** 0.5


def test_fitted_px4_reaches_5m_s_given_time() -> None:
    # The 4-5 s steps end at ~80 % (above), but PX4's integrator removes the drag error: real PX4 reaches a 5 m/s
    # command, its 45 deg tilt limit far away. Forward (yaw 0 = north) and lateral (east).
    assert top_speed_m_s(PX4_VEHICLE) > 5.5
    assert _speed_after(PX4_VEHICLE, 5.0, 0.0, 4.0) < 0.86 * 5.0
    assert _speed_after(PX4_VEHICLE, 5.0, 0.0, 20.0) >= 4.9
    assert _speed_after(PX4_VEHICLE, 5.0, 0.0, 40.0) == pytest.approx(5.0, abs=0.05)
    assert _speed_after(PX4_VEHICLE, 0.0, 2.0, 40.0) >= 0.95 * 2.0  # the weaker lateral integrator: slower
    assert _speed_after(ARDUPILOT_VEHICLE, 5.0, 0.0, 10.0) == pytest.approx(5.0, abs=0.05)
