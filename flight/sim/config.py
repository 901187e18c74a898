"""How to run the simulated autopilot (`SimConfig`): which personality, where it listens, how fast simulated time
runs, where home is, the vehicle's dynamics, parameter overrides and the faults scheduled for the run.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

from flight.control.checks import check_range
from flight.control.types import ConfigError
from flight.sim.faults import ScheduledFault
from flight.sim.personality import AUTOPILOTS, PX4, personality
from flight.sim.transport import parse_address
from flight.sim.vehicle import VehicleParams, vehicle_params_for


@dataclass(frozen=True)
class SimConfig:
    """How to run the simulated autopilot. Times are simulated seconds from start()."""

    autopilot: str = PX4  # "px4" or "ardupilot"
    listen: tuple[str, ...] = (
        "udp:127.0.0.1:0",
    )  # udp:HOST:PORT / tcp:HOST:PORT, loopback, port 0 = ephemeral
    gcs_out: tuple[
        str, ...
    ] = ()  # udp:127.0.0.1:PORT targets that get telemetry pushed unasked (QGC on 14550)
    speedup: float = 1.0  # simulated seconds per wall second, 0.1..100
    boot_delay_s: float = 1.2  # first HEARTBEAT after this long
    ekf_gps_delay_s: float | None = (
        None  # estimator uses GPS (arming in position modes allowed) after this; None = PX4 3 s, ArduPilot 35 s
    )
    gps_fix_delay_s: float = 2.0  # GPS 3D fix after this (capped at ekf_gps_delay_s)
    home_lat_deg: float = 47.397742
    home_lon_deg: float = 8.545594
    home_alt_m: float = 488.0  # AMSL
    vehicle: VehicleParams | None = None  # None = the personality's fitted vehicle (flight.sim.vehicle)
    seed: int = 0  # packet-loss random stream
    physics_dt_s: float = 0.01  # kinematic step, simulated seconds
    system_id: int = 1
    params: dict[str, float] = field(
        default_factory=dict
    )  # overrides of the personality's parameter defaults
    faults: tuple[ScheduledFault, ...] = ()  # applied when the simulated time reaches each one's at_s

    def __post_init__(self) -> None:
        if self.autopilot not in AUTOPILOTS:
            raise ConfigError(
                f"autopilot={self.autopilot!r} is not supported; allowed: {', '.join(AUTOPILOTS)}"
            )
        for key in ("listen", "gcs_out", "faults"):
            value = getattr(self, key)
            if isinstance(value, str):
                value = (value,)
            object.__setattr__(self, key, tuple(value))
        if self.vehicle is None:
            object.__setattr__(self, "vehicle", vehicle_params_for(self.autopilot))
        if not self.listen:
            raise ConfigError("listen=() is empty; give at least one udp:HOST:PORT or tcp:HOST:PORT")
        for text in self.listen:
            parse_address(text, "listen")
        for text in self.gcs_out:
            addr = parse_address(text, "gcs_out")
            if addr.kind != "udp" or addr.port == 0:
                raise ConfigError(
                    f"gcs_out={text!r}: must be udp:127.0.0.1:PORT with a fixed port (e.g. 14550)"
                )
        ranges = {
            "speedup": (0.1, 100.0),
            "boot_delay_s": (0.0, 60.0),
            "gps_fix_delay_s": (0.0, 600.0),
            "home_lat_deg": (-89.0, 89.0),
            "home_lon_deg": (-180.0, 180.0),
            "home_alt_m": (-500.0, 9000.0),
            "physics_dt_s": (0.001, 0.05),
        }
        if self.ekf_gps_delay_s is not None:
            ranges["ekf_gps_delay_s"] = (0.0, 600.0)
        for key, (lo, hi) in ranges.items():
            check_range(f"sim.{key}", getattr(self, key), lo, hi)
        check_range("sim.system_id", self.system_id, 1, 255, integer=True)
        for fault in self.faults:
            if fault.kind in ("mode", "refuse_mode"):
                personality(self.autopilot).resolve_mode_name(fault.arg)  # an unknown mode is a ConfigError now
        specs = {p.name for p in personality(self.autopilot).params}
        for name, value in self.params.items():
            if name not in specs:
                raise ConfigError(
                    f"sim.params: {name!r} is not a {self.autopilot} parameter of the simulator"
                )
            check_range(f"sim.params.{name}", value, -math.inf, math.inf)

    @property
    def resolved_ekf_gps_delay_s(self) -> float:
        if self.ekf_gps_delay_s is not None:
            return float(self.ekf_gps_delay_s)
        return 3.0 if self.autopilot == PX4 else 35.0


__all__ = ["SimConfig"]
