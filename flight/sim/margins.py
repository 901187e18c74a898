"""Stability margins of the follow controller in the closed-loop harness: how much extra delay and how much more
loop gain it takes before the closed loop oscillates, on a given simulated vehicle. Simulated time only.

The criterion (docs/controller.md, "Stability margins"): a run *oscillates* when, after its disturbance, a loop
error changes sign at least `OSCILLATION_CROSSINGS` times outside a dead band (1.5 cycles or more: a decaying
response with <~25 % overshoot crosses once), or the harness's own growth check calls it unstable, or an error
is not finite. The errors and bands: yaw step, bearing +-5 % of the step; follow, centre error +-2 % of the image
width and range error +-5 % of the follow distance. The margin is the largest value of a sweep (extra delay from
0, gain factor from 1) below the first value that oscillates, refined by bisection.
"""
from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, replace

from flight.control.follow_config import FollowConfig, FollowGains
from flight.control.pid import PidGains
from flight.sim.harness import SCENARIOS, HarnessSetup, Scenario, ScenarioResult, run_scenario, sign_changes

OSCILLATION_CROSSINGS = 3  # sign changes outside the band that count as sustained oscillation
YAW_BAND_FRAC = 0.05  # of the yaw step
CENTER_BAND_FRAC = 0.02  # of the image width
RANGE_BAND_FRAC = 0.05  # of the follow distance
BASE_LATENCY_S = 0.05  # today's capture -> setpoint median (README, bench pipeline: 46.8-50.5 ms)
BASE_OBS_RATE_HZ = 30.0
MARGIN_SCENARIOS = ("yaw_step", "walk_circle")  # the yaw loop alone; both loops on a turning target
MAX_EXTRA_DELAY_S = 1.0
MAX_GAIN_FACTOR = 10.0


def crossings(times_s: Sequence[float], error: Sequence[float], band: float, from_s: float) -> int:
    """Sign changes of `error` from `from_s` on, counting only excursions beyond +-band (pure)."""
    return sign_changes([e for t, e in zip(times_s, error) if t >= from_s and math.isfinite(e)], band)


def oscillates(result: ScenarioResult, follow_distance_m: float) -> bool:
    """The criterion of this module, applied to one harness run."""
    sc = result.scenario
    times = [r.time_s for r in result.trace]
    if sc.kind == "yaw_step":
        series = [([r.bearing_deg for r in result.trace], YAW_BAND_FRAC * abs(sc.step_deg), sc.step_at_s)]
    else:
        series = [
            ([r.center_err_frac for r in result.trace], CENTER_BAND_FRAC, sc.eval_from_s),
            ([(r.range_m - follow_distance_m) / follow_distance_m for r in result.trace], RANGE_BAND_FRAC,
             sc.eval_from_s),
        ]
    for values, band, start in series:
        late = [v for t, v in zip(times, values) if t >= start]
        if any(not math.isfinite(v) for v in late) and sc.kind == "yaw_step":
            return True  # target out of view
        if crossings(times, values, band, start) >= OSCILLATION_CROSSINGS:
            return True
    return not bool(result.metrics["stable"])


def first_failure(ok: Callable[[float], bool], start: float, stop: float, step: float, resolution: float) -> float:
    """Largest x in [start, stop] with ok(x) true for every swept value up to it: sweep by `step`, then bisect
    between the last good and the first bad value down to `resolution`. `stop` when nothing fails; start - step
    when `start` itself fails."""
    if not ok(start):
        return start - step
    good, x = start, start
    while True:
        x = min(stop, x + step)
        if not ok(x):
            bad = x
            break
        good = x
        if x >= stop:
            return stop
    while bad - good > resolution:
        mid = 0.5 * (good + bad)
        if ok(mid):
            good = mid
        else:
            bad = mid
    return good


def scale_gains(config: FollowConfig, factor: float) -> FollowConfig:
    """The same config with every PID gain (kp, ki, kd of yaw, distance, altitude) times `factor`; the
    feed-forward, filters and limits unchanged."""
    def scaled(g: PidGains) -> PidGains:
        return replace(g, kp=g.kp * factor, ki=g.ki * factor, kd=g.kd * factor)

    gains: FollowGains = config.gains
    return replace(config, gains=replace(gains, yaw=scaled(gains.yaw), distance=scaled(gains.distance),
                                         altitude=scaled(gains.altitude)))


def margin_scenarios(latency_s: float = BASE_LATENCY_S, obs_rate_hz: float = BASE_OBS_RATE_HZ) -> list[Scenario]:
    return [replace(SCENARIOS[name], latency_s=latency_s, obs_rate_hz=obs_rate_hz) for name in MARGIN_SCENARIOS]


@dataclass(frozen=True)
class Margins:
    """Margins of one (vehicle, config); each the smallest over MARGIN_SCENARIOS."""

    base_latency_ms: float  # frame latency every run already has
    delay_margin_ms: float  # extra, unmodelled setpoint -> vehicle delay before oscillation
    gain_margin: float  # factor on every PID gain before oscillation
    limiting_delay: str  # the scenario that set each margin
    limiting_gain: str


def stable_with(scenario: Scenario, config: FollowConfig, setup: HarnessSetup) -> bool:
    return not oscillates(run_scenario(scenario, config, setup), config.follow_distance_m)


def measure(config: FollowConfig | None = None, setup: HarnessSetup | None = None,
            latency_s: float = BASE_LATENCY_S) -> Margins:
    """Delay margin (5 ms resolution, up to 1 s) and gain margin (0.05 resolution, up to 10x)."""
    config = config or FollowConfig()
    setup = setup or HarnessSetup()
    delays, gains = {}, {}
    for sc in margin_scenarios(latency_s):
        delays[sc.name] = first_failure(
            lambda d, sc=sc: stable_with(sc, config, replace(setup, command_delay_s=d)),
            0.0, MAX_EXTRA_DELAY_S, 0.04, 0.005)
        gains[sc.name] = first_failure(
            lambda k, sc=sc: stable_with(sc, scale_gains(config, k), setup), 1.0, MAX_GAIN_FACTOR, 0.5, 0.05)
    d_name = min(delays, key=delays.__getitem__)
    g_name = min(gains, key=gains.__getitem__)
    return Margins(base_latency_ms=round(1e3 * latency_s, 1), delay_margin_ms=round(1e3 * delays[d_name], 1),
                   gain_margin=round(gains[g_name], 2), limiting_delay=d_name, limiting_gain=g_name)


__all__ = ["Margins", "crossings", "first_failure", "measure", "oscillates", "scale_gains"]
