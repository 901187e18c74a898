"""The application's errors, in one place: every error `app` raises on purpose is an `AppError`.

The flight and tracker packages keep their own roots (`flight.control.types.FlightError`, `tracker.types.TrackerError`);
`app` catches those at its edges. Each class below also keeps the built-in base its callers have always caught
(ValueError for bad input, RuntimeError for a run that cannot go on), so `except ValueError` stays correct.
"""
from __future__ import annotations

from flight.control.errors import ConfigError


class AppError(Exception):
    """Root of the application's errors."""


class OperatorRefused(AppError, ValueError):
    """An operator request (select a target, start follow) that the application refuses now.

    `reason` is the one line the web page, QGroundControl (STATUSTEXT / camera-protocol result) and the run log
    show; it names what was wrong and what is allowed.
    """

    def __init__(self, reason: str) -> None:
        self.reason = reason
        super().__init__(reason)


class StationConfigError(AppError, ValueError):
    """A station config is invalid; `problems` lists one line per bad key (key, value, allowed range)."""

    def __init__(self, source: str, problems: list[str]) -> None:
        self.source = source
        self.problems = problems
        super().__init__(f"{source}: {len(problems)} problem(s):\n  " + "\n  ".join(problems))


class IngestError(AppError, RuntimeError):
    """A source cannot be opened or is not supported on this machine."""


class StateError(AppError, RuntimeError):
    """A transition the state machine does not allow."""


class PipelineError(AppError, RuntimeError):
    """The run could not go on (the link's safe stop has run); the message says why."""


class GcsError(AppError, RuntimeError):
    """Root of the ground-station runtime errors (a port that cannot be opened, a missing key file)."""


class GcsConfigError(ConfigError):
    """A ground-station setting is unknown, of the wrong type, out of range, or inconsistent."""
