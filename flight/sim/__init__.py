"""The simulated autopilot: a kinematic multicopter behind a MAVLink endpoint with PX4 and ArduPilot personalities.

Product code: the demo, the sim tests and a user's QGroundControl all talk to it. `SimAutopilot` and `SimConfig`
are imported lazily so `flight.sim.vehicle` stays free of pymavlink.
"""

from __future__ import annotations

__all__ = ["SimAutopilot", "SimConfig"]


def __getattr__(name: str):
    if name in __all__:
        from flight.sim import autopilot

        return getattr(autopilot, name)
    raise AttributeError(f"module 'flight.sim' has no attribute {name!r}")
