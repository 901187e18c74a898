"""The config helpers of the `flight` package: the one range check, with one message format (key, value, what is
allowed), and the one merge of nested settings mappings (station overrides, per-autopilot tunes).

Settings that arrive as a station file are pydantic models (constraints stated on the field); the pure core's
small frozen dataclasses (PID gains, simulator parameters) check themselves with these helpers.
"""
from __future__ import annotations

import math
from collections.abc import Iterable
from typing import Any

from flight.control.errors import ConfigError


def check_range(key: str, value: object, lo: float, hi: float, *, integer: bool = False,
                error: type[Exception] = ConfigError) -> float:
    """Return `value` (as float, or int with `integer`) if it is a finite number in [lo, hi], else raise `error`.

    The message is always ``{key}={value!r} is out of range; allowed <an integer | a number> in {lo}..{hi}``.
    """
    kind = "an integer" if integer else "a number"
    ok_type = isinstance(value, int) if integer else isinstance(value, (int, float))
    if isinstance(value, bool) or not ok_type or not math.isfinite(float(value)) or not lo <= value <= hi:
        raise error(f"{key}={value!r} is out of range; allowed {kind} in {lo}..{hi}")
    return int(value) if integer else float(value)


def check_choice(key: str, value: object, allowed: Iterable[object], *,
                 error: type[Exception] = ConfigError) -> None:
    """Raise `error` unless `value` is one of `allowed`: ``{key}={value!r} is not allowed; allowed one of [...]``."""
    options = list(allowed)
    if value not in options:
        raise error(f"{key}={value!r} is not allowed; allowed one of {options}")


def merge(base: dict[str, Any], override: dict[str, Any]) -> dict[str, Any]:
    """Recursive dict merge (override wins); lists and scalars are replaced. Neither input is changed."""
    out = dict(base)
    for key, value in override.items():
        if isinstance(value, dict) and isinstance(out.get(key), dict):
            out[key] = merge(out[key], value)
        else:
            out[key] = value
    return out
