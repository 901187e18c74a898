"""The pure PID: signs, limits, anti-windup, derivative on measurement with its low-pass, NaN handling."""
from __future__ import annotations

import math

import pytest

from flight.control.pid import PidGains, PidState, pid_step
from flight.control.types import ConfigError


def _run(gains: PidGains, setpoint: float, measurements: list[float], dt: float = 0.02,
         lo: float = -10.0, hi: float = 10.0) -> tuple[PidState, list[float]]:
    state, outs = PidState(), []
    for m in measurements:
        state, out, _ = pid_step(state, gains, setpoint, m, dt, lo, hi)
        outs.append(out)
    return state, outs


@pytest.mark.parametrize(
    ("setpoint", "measurement", "expected"),
    [(1.0, 0.0, 2.0), (0.0, 1.0, -2.0), (0.0, 0.0, 0.0), (100.0, 0.0, 10.0), (-100.0, 0.0, -10.0)],
)
def test_proportional_sign_and_output_limits(setpoint: float, measurement: float, expected: float) -> None:
    _, out, _ = pid_step(PidState(), PidGains(kp=2.0), setpoint, measurement, 0.02, -10.0, 10.0)
    assert out == pytest.approx(expected)


def test_integral_removes_steady_error_and_is_capped() -> None:
    state, outs = _run(PidGains(kp=0.0, ki=1.0), 1.0, [0.0] * 50)
    assert outs[-1] == pytest.approx(1.0, rel=1e-6)  # 50 steps x 0.02 s x error 1
    state, _ = _run(PidGains(kp=0.0, ki=1.0, i_limit=0.3), 1.0, [0.0] * 500)
    assert state.integral_term == pytest.approx(0.3)


def test_anti_windup_stops_integrating_at_the_limit() -> None:
    gains = PidGains(kp=5.0, ki=2.0)
    state, outs = _run(gains, 10.0, [0.0] * 500, lo=-1.0, hi=1.0)  # saturated the whole time
    assert outs[-1] == 1.0
    assert state.integral_term < 0.05  # it did not wind up behind the saturated output
    # so as soon as the error reverses, the output follows without a long unwinding delay
    _, out, _ = pid_step(state, gains, 0.0, 1.0, 0.02, -1.0, 1.0)
    assert out < 0.0


def test_derivative_acts_on_measurement_not_on_setpoint_changes() -> None:
    gains = PidGains(kp=0.0, kd=1.0, d_filter_tau_s=0.0)
    state, _ = _run(gains, 0.0, [0.0, 0.0])
    _, out, _ = pid_step(state, gains, 5.0, 0.0, 0.02, -100.0, 100.0)  # set point jumps, measurement still
    assert out == 0.0
    _, out, _ = pid_step(state, gains, 0.0, 0.1, 0.02, -100.0, 100.0)  # measurement rises at 5 units/s
    assert out == pytest.approx(-5.0)


def test_derivative_low_pass_softens_a_jump() -> None:
    raw = PidGains(kp=0.0, kd=1.0, d_filter_tau_s=0.0)
    filtered = PidGains(kp=0.0, kd=1.0, d_filter_tau_s=0.2)
    _, outs_raw = _run(raw, 0.0, [0.0, 1.0, 1.0, 1.0], lo=-1000, hi=1000)
    _, outs_f = _run(filtered, 0.0, [0.0, 1.0, 1.0, 1.0], lo=-1000, hi=1000)
    assert outs_raw[1] == pytest.approx(-50.0)
    assert -10.0 < outs_f[1] < 0.0  # a fraction of the spike, spread over the following steps
    assert outs_f[2] < 0.0 and outs_raw[2] == 0.0


def test_first_step_has_no_derivative_kick() -> None:
    _, out, terms = pid_step(PidState(), PidGains(kp=0.0, kd=10.0), 0.0, 123.0, 0.02, -1e3, 1e3)
    assert out == 0.0 and terms.d == 0.0


@pytest.mark.parametrize(
    ("measurement", "dt"), [(math.nan, 0.02), (math.inf, 0.02), (0.0, math.nan), (0.0, -math.inf)]
)
def test_non_finite_inputs_leave_the_state_alone(measurement: float, dt: float) -> None:
    state, _ = _run(PidGains(kp=1.0, ki=1.0), 1.0, [0.0] * 10)
    new_state, out, _ = pid_step(state, PidGains(kp=1.0, ki=1.0), 1.0, measurement, dt, -10.0, 10.0)
    assert new_state == state
    assert out == pytest.approx(state.last_output)


def test_dead_banded_error_overrides_the_proportional_error() -> None:
    _, out, _ = pid_step(PidState(), PidGains(kp=1.0), 0.0, -3.0, 0.02, -10.0, 10.0, error=0.0)
    assert out == 0.0


def test_reset_state_is_the_default_state() -> None:
    assert PidState() == PidState(integral_term=0.0, d_filtered=0.0, last_output=0.0)
    assert math.isnan(PidState().prev_measurement)


@pytest.mark.parametrize(
    ("gains", "message"),
    [
        (PidGains(kp="5"), "gains.yaw.kp='5' is out of range; allowed a number in 0.0..1000.0"),  # type: ignore[arg-type]
        (PidGains(ki=-1.0), "gains.yaw.ki=-1.0 is out of range; allowed a number in 0.0..1000.0"),
        (PidGains(kd=math.nan), "gains.yaw.kd=nan is out of range; allowed a number in 0.0..1000.0"),
        (PidGains(i_limit=True), "gains.yaw.i_limit=True is out of range; allowed a number in 0.0..1000000.0"),  # type: ignore[arg-type]
    ],
)
def test_gain_errors_use_the_flight_range_check_message(gains: PidGains, message: str) -> None:
    with pytest.raises(ConfigError) as info:
        gains.validate("gains.yaw")
    assert str(info.value) == message
