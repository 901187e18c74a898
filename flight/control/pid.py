"""A pure, dt-driven PID: immutable gains and state, `pid_step(state, gains, ...) -> (state, output)`.
More in docs/module_notes.md (flight.control.pid).
"""
from __future__ import annotations

import math
from dataclasses import dataclass

from flight.control.checks import check_range


@dataclass(frozen=True)
class PidGains:
    """Gains of one loop; the output units are the loop's command units (m/s or deg/s)."""

    kp: float = 1.0  # output per unit of error
    ki: float = 0.0  # output per unit of error-second
    kd: float = 0.0  # output per unit/s of measurement rate (derivative on measurement)
    d_filter_tau_s: float = 0.1  # time constant of the low-pass on the derivative term; 0 = unfiltered
    i_limit: float | None = None  # cap on |integral term| in output units; None = the output limits only

    def validate(self, prefix: str) -> None:
        check_range(f"{prefix}.kp", self.kp, 0.0, 1000.0)
        check_range(f"{prefix}.ki", self.ki, 0.0, 1000.0)
        check_range(f"{prefix}.kd", self.kd, 0.0, 1000.0)
        check_range(f"{prefix}.d_filter_tau_s", self.d_filter_tau_s, 0.0, 10.0)
        if self.i_limit is not None:
            check_range(f"{prefix}.i_limit", self.i_limit, 0.0, 1e6)


@dataclass(frozen=True)
class PidState:
    """Everything a PID remembers between steps. `PidState()` is the reset state."""

    integral_term: float = 0.0  # ki * integral of error, in output units (so gain changes do not bump it)
    prev_measurement: float = math.nan  # NaN = no previous sample: the first step has no derivative
    d_filtered: float = 0.0  # low-passed measurement rate, units/s
    last_output: float = 0.0


@dataclass(frozen=True)
class PidTerms:
    """The three contributions of the last step, for diagnostics."""

    p: float
    i: float
    d: float


def pid_step(
    state: PidState,
    gains: PidGains,
    setpoint: float,
    measurement: float,
    dt_s: float,
    out_min: float,
    out_max: float,
    error: float | None = None,
) -> tuple[PidState, float, PidTerms]:
    """One update. error = setpoint - measurement unless `error` is given (a dead-banded error, say); the derivative
    always acts on the raw measurement, so setpoint changes and dead-band edges give no derivative kick.

    Non-finite inputs never reach the state: a NaN measurement or dt leaves the state as it was and returns the
    previous output clamped to the limits. dt_s <= 0 updates the proportional term only.
    """
    lo, hi = (out_min, out_max) if out_min <= out_max else (out_max, out_min)
    e = (setpoint - measurement) if error is None else error
    if not (math.isfinite(e) and math.isfinite(measurement) and math.isfinite(dt_s)):
        held = min(hi, max(lo, state.last_output)) if math.isfinite(state.last_output) else 0.0
        return state, held, PidTerms(0.0, state.integral_term, 0.0)
    dt = max(0.0, dt_s)

    d_filtered = state.d_filtered
    if dt > 0.0 and math.isfinite(state.prev_measurement):
        rate = (measurement - state.prev_measurement) / dt
        alpha = dt / (gains.d_filter_tau_s + dt)
        d_filtered = d_filtered + alpha * (rate - d_filtered)
        if not math.isfinite(d_filtered):  # an absurd jump in the measurement must not poison the state
            d_filtered = 0.0
    p = gains.kp * e
    d = -gains.kd * d_filtered

    i_cap = max(abs(lo), abs(hi))
    if gains.i_limit is not None:
        i_cap = min(i_cap, gains.i_limit)
    integral = state.integral_term
    if dt > 0.0 and gains.ki > 0.0:
        candidate = integral + gains.ki * e * dt
        unsat = p + integral + d
        # Conditional integration: while the output is pinned at a limit, do not integrate further into it.
        if not ((unsat >= hi and e > 0.0) or (unsat <= lo and e < 0.0)):
            integral = candidate
    integral = min(i_cap, max(-i_cap, integral)) if gains.ki > 0.0 else 0.0
    total = p + integral + d
    output = min(hi, max(lo, total)) if not math.isnan(total) else min(hi, max(lo, 0.0))
    new_state = PidState(
        integral_term=integral, prev_measurement=measurement, d_filtered=d_filtered, last_output=output
    )
    return new_state, output, PidTerms(p, integral, d)


__all__ = ["PidGains", "PidState", "PidTerms", "pid_step"]
