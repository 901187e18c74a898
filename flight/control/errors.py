"""The error tree of flight/: one root, configuration errors and the link's typed failures.

Its own module so that the checks (flight.control.checks) and the value types (flight.control.types) can both use it.
"""
from __future__ import annotations


class FlightError(Exception):
    """Root of every error raised by flight/."""


class ConfigError(FlightError, ValueError):
    """A configuration value is unknown, of the wrong type or out of range."""


class FlightLinkError(FlightError):
    """Root of link errors."""


class CommandRejected(FlightLinkError):
    """The autopilot refused a command; `result` carries its answer (MAV_RESULT name/number or MAVSDK result)."""

    def __init__(self, command: str, result: object, detail: str = "") -> None:
        self.command = command
        self.result = result
        self.detail = detail
        super().__init__(f"{command} rejected by the autopilot: {result}" + (f" ({detail})" if detail else ""))


class LinkLost(FlightLinkError):
    """No heartbeat from the vehicle for longer than the configured link-loss time."""


class LinkTimeout(FlightLinkError):
    """A wait ran out; the message names what is still missing."""


class BadUrl(FlightLinkError, ValueError):
    """A connection URL that neither backend can open."""
