"""The simulated autopilot's mutable vehicle state, shared by its handlers (modes, commands, battery, streams;
their common base `Handler`). Owned by the autopilot's loop thread: every handler runs under its lock.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from flight.sim import control
from flight.sim.params import ParamStore
from flight.sim.personality import ModeSpec, Personality
from flight.sim.vehicle import VehicleTruth


@dataclass
class SimState:
    """What the simulated autopilot knows and remembers between physics steps. Times are simulated seconds."""

    truth: VehicleTruth  # the vehicle as it really is
    mode: ModeSpec  # the flight mode now
    sim_time_s: float = 0.0
    booted: bool = False  # first HEARTBEAT sent; messages are handled from then on
    gps_fix: bool = False
    position_valid: bool = False  # the estimator uses GPS
    home_valid: bool = False
    hold_point: tuple[float, float, float] | None = None  # NED point a hold mode holds (None: brake first)
    takeoff_down_m: float | None = None  # take-off target (down, m) while a take-off is under way
    takeoff_started_s: float = 0.0
    rtl_phase: str = ""  # "climb" | "return" | "land"
    rtl_climb_point: tuple[float, float] | None = None
    target: control.Target | None = None  # the last valid offboard / guided setpoint, decoded
    last_setpoint_s: float = -math.inf  # when the last valid offboard / guided setpoint arrived
    guided_timed_out: bool = False  # ArduPilot: GUID_TIMEOUT passed since the last velocity target
    ground_time_s: float = 0.0  # time on the ground since touch-down (auto-disarm)
    airborne_since_arm: bool = False
    flying: bool = False  # has climbed clear of the ground since the last touch-down
    consumed_mah: float = 0.0
    energy_j: float = 0.0
    battery_warned: int = 0  # the highest battery warning level already announced


@dataclass(eq=False)
class Handler:
    """What every handler of the simulated autopilot works on: the shared state, the personality, the parameters."""

    state: SimState
    p: Personality  # the autopilot being simulated (identity, modes, parameters, streams)
    params: ParamStore


__all__ = ["Handler", "SimState"]
