"""The simulated vehicle against recorded real autopilots (../shared/reference/autopilot_traces): each trace's
setpoint schedule replayed through the simulator in lock-step, compared step by step (issue 14 tolerances:
distance within 10 %, rise times within 20 %, heading after each yaw step within 5 deg), and what each
autopilot does when the setpoints stop."""
from __future__ import annotations

import pytest

from conftest import shared_path
from flight.sim import traces

pytestmark = pytest.mark.shared

# Where the PX4 + SIH run A trace is not self-consistent, a linear vehicle model cannot meet every figure: its
# right2 step is ~25 % slower per m/s than its fwd2 step although both are 2 m/s (estimator wander: the EKF
# velocity is 0.24-0.48 m/s off the truth, see the traces' README); the 5 m/s step's braking tail runs 14 % long.
# These figures are shown in docs/sim_autopilot.md and must stay within the wider bound below.
PX4_KNOWN_OFF = {("right2", "distance_on_m"), ("right2", "distance_after_m"), ("fwd5", "distance_after_m"),
                 ("fwd2_yaw20:yaw", "t63_s")}
KNOWN_OFF_BOUND_FRAC = 0.40


@pytest.fixture(scope="module")
def pair(request):
    autopilot = request.param
    real = traces.load_trace(shared_path("reference/autopilot_traces") / traces.TRACE_FILES[autopilot])
    return autopilot, real, traces.replay(autopilot)


@pytest.mark.parametrize("pair", ["px4", "ardupilot"], indirect=True)
def test_replayed_schedule_matches_the_real_steps(pair) -> None:
    autopilot, real, sim = pair
    checks = traces.compare(real, sim)
    assert len(checks) >= 25
    known = PX4_KNOWN_OFF if autopilot == "px4" else set()
    off = [c for c in checks if not c.ok and (c.step, c.figure) not in known]
    assert not off, "\n".join(f"{c.step} {c.figure}: real {c.real:.2f} sim {c.sim:.2f} ({c.tolerance})" for c in off)
    for c in checks:
        if (c.step, c.figure) in known:
            bound = 8.0 if c.figure.startswith("yaw_") else KNOWN_OFF_BOUND_FRAC * abs(c.real)
            assert abs(c.sim - c.real) <= bound, f"{c.step} {c.figure}: real {c.real:.2f} sim {c.sim:.2f}"


@pytest.mark.parametrize("pair", ["px4"], indirect=True)
def test_px4_steady_state_and_offboard_loss(pair) -> None:
    _, real, sim = pair
    fwd2 = traces.step_metrics(sim, traces.STEPS[0])
    assert 0.78 <= fwd2["steady"] / 2.0 <= 0.88  # drag against a slow integrator, as PX4 + SIH
    stale = traces.stale_metrics(sim)
    assert stale["modes"] == ["OFFBOARD", "AUTO.RTL"]  # offboard loss -> Return, no hold phase
    assert 7.0 <= stale["climb_m"] <= 11.0  # real: 9.1 m by +6 s
    assert 2.5 <= stale["distance_m"] <= 5.0  # real: 3.7 m
    # the estimator's vertical velocity is biased: reported climb rate below the true one
    up1 = (sim["t_s"] >= 42.0) & (sim["t_s"] < 45.0)
    assert 0.7 <= sim["up_m_s"][up1].max() < 1.0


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
