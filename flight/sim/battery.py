"""The simulated autopilot's battery: energy and charge drawn per physics step, and the low / critical /
emergency warnings each autopilot announces (PX4 BAT_*_THR; ArduCopter's fixed 20 % and 10 %).
"""

from __future__ import annotations

from dataclasses import dataclass

from pymavlink.dialects.v20 import ardupilotmega as mav

from flight.sim.personality import PX4
from flight.sim.state import Handler
from flight.sim.streams import Streams
from flight.sim.vehicle import VehicleParams, VehicleTruth, battery_voltage_v


@dataclass(eq=False)
class Battery(Handler):
    """Battery accounting and warnings on the shared state."""

    vehicle: VehicleParams
    streams: Streams

    def crit_threshold(self) -> float:
        """Charge fraction below which the battery is critical (no arming, MAV_STATE_CRITICAL)."""
        return self.params.get("BAT_CRIT_THR") if self.p.name == PX4 else 0.10

    def account(self, before: VehicleTruth, dt: float) -> None:
        vp = self.vehicle
        power = vp.battery_hover_power_w if before.in_air else vp.battery_idle_power_w
        self.state.energy_j += power * dt
        self.state.consumed_mah += power / max(1.0, battery_voltage_v(before, vp)) * dt / 3.6

    def check(self) -> None:
        """Announce the highest warning level reached, once."""
        frac = self.state.truth.battery_frac
        if self.p.name == PX4:
            levels = (
                (self.params.get("BAT_EMERGEN_THR"), 3, "Emergency battery level! Land immediately"),
                (self.params.get("BAT_CRIT_THR"), 2, "Critical battery level! Land now"),
                (self.params.get("BAT_LOW_THR"), 1, "Low battery level! Return advised"),
            )
        else:
            volt = battery_voltage_v(self.state.truth, self.vehicle)
            levels = (
                (0.10, 2, f"Battery 1 is critical {volt:.2f}V"),
                (0.20, 1, f"Battery 1 is low {volt:.2f}V"),
            )
        for threshold, level, text in levels:
            if frac < threshold:
                if self.state.battery_warned < level:
                    self.state.battery_warned = level
                    self.streams.statustext(
                        mav.MAV_SEVERITY_CRITICAL if level > 1 else mav.MAV_SEVERITY_WARNING, text
                    )
                return


__all__ = ["Battery"]
