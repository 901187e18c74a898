"""Flight: turns a tracked box into safe setpoints and speaks MAVLink to PX4 and ArduPilot.

Knows nothing of images or torch. The pure core is `flight/control/` (pid, controller, safety, ...); the I/O that
flies a vehicle is `flight/link/`; the simulated autopilot `flight/sim/`.
"""
from __future__ import annotations

from flight.control.types import (
    CameraModel,
    CommandRejected,
    ConfigError,
    FlightError,
    FlightLinkError,
    LinkLost,
    LinkTimeout,
    Observation,
    VehicleState,
    VelocityBodyCmd,
)

__all__ = [
    "CameraModel",
    "CommandRejected",
    "ConfigError",
    "FlightError",
    "FlightLinkError",
    "LinkLost",
    "LinkTimeout",
    "Observation",
    "VehicleState",
    "VelocityBodyCmd",
    "connect",
]


def __getattr__(name: str):
    if name == "connect":
        from flight.link.connection import connect

        return connect
    raise AttributeError(f"module 'flight' has no attribute {name!r}")
