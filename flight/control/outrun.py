"""The outrun episode ("the target outruns the vehicle", ControlStatus.outrun): a pure detector over the follow's
range, forward command and speeds, stepped by flight.control.controller once a command.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

# while following, the range more than OUTRUN_RANGE_FRAC
# beyond the hold distance with the forward command at OUTRUN_SATURATION_FRAC of its limit or more and the target
# (its estimated speed along the line of sight) faster than the vehicle (telemetry) by OUTRUN_MARGIN_M_S, all for
# OUTRUN_S, and the range grown by OUTRUN_GROWTH_FRAC of the hold distance meanwhile (a vehicle that lags but closes
# in again is not outrun); the episode ends when the range is back within OUTRUN_CLEAR_FRAC or following stops
OUTRUN_RANGE_FRAC = 0.15
OUTRUN_GROWTH_FRAC = 0.02
OUTRUN_MARGIN_M_S = 0.2
OUTRUN_CLEAR_FRAC = 0.10
OUTRUN_SATURATION_FRAC = 0.95
OUTRUN_S = 2.0


@dataclass(frozen=True)
class Episode:
    """Whether an episode is under way (reported once, at its start), and since when (capture s) the range has run
    away at full forward command with the range then (NaN: not running away)."""

    active: bool = False
    since_s: float = math.nan
    range_m: float = math.nan


_CLEAR = Episode()


def _finite(value: float) -> bool:
    return value is not None and math.isfinite(value)


def step(episode: Episode, *, following: bool, range_m: float, hold_m: float, forward_m_s: float,
         max_forward_m_s: float, target_m_s: float, own_m_s: float, now_s: float) -> Episode:
    """The episode after this step (OUTRUN_*): the range runs away although the forward command is at its limit.
    `target_m_s` is the target's estimated speed along the line of sight, `own_m_s` the vehicle's (NaN: unknown)."""
    if not following:
        return _CLEAR
    excess = (range_m - hold_m) / hold_m
    if episode.active:
        return _CLEAR if excess < OUTRUN_CLEAR_FRAC else episode
    saturated = forward_m_s >= OUTRUN_SATURATION_FRAC * max_forward_m_s
    faster = not (_finite(target_m_s) and _finite(own_m_s)) or target_m_s > own_m_s + OUTRUN_MARGIN_M_S
    if excess <= OUTRUN_RANGE_FRAC or not saturated or not faster:
        return _CLEAR
    if not _finite(episode.since_s):
        return Episode(False, now_s, range_m)
    if now_s - episode.since_s < OUTRUN_S:
        return episode
    if range_m >= episode.range_m + OUTRUN_GROWTH_FRAC * hold_m:  # farther after OUTRUN_S at full command
        return Episode(True, episode.since_s, episode.range_m)
    return Episode(False, now_s, range_m)  # holding or closing: look again
