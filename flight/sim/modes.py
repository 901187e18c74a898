"""Flight modes of the simulated autopilot: mode changes and their refusals, what each mode flies (hold, take-off,
land, return, offboard / guided), the offboard-loss and GUIDED-timeout failsafes, landing and auto-disarm, and the
mode bits HEARTBEAT reports. Pure logic on the shared state; the loop thread calls it under the autopilot's lock.
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass, field, replace

from pymavlink.dialects.v20 import ardupilotmega as mav

from flight.sim import control
from flight.sim.battery import Battery
from flight.sim.personality import (
    ARDUPILOT,
    GUIDED,
    HOLD,
    LAND,
    MISSION,
    OFFBOARD,
    PX4,
    RTL,
    TAKEOFF,
    ModeSpec,
)
from flight.sim.state import Handler
from flight.sim.streams import Streams
from flight.sim.vehicle import VehicleParams, VelocityTarget

log = logging.getLogger(__name__)

# MAV_RESULT shorthands
ACCEPTED = mav.MAV_RESULT_ACCEPTED
DENIED = mav.MAV_RESULT_DENIED
UNSUPPORTED = mav.MAV_RESULT_UNSUPPORTED
FAILED = mav.MAV_RESULT_FAILED

_LAND_DETECT_S = 1.0  # time on the ground before the land detector says "landed"
_HOLD_CAPTURE_SPEED_M_S = 0.3  # hold modes brake first, then hold where the vehicle stopped
_AUTO_BEHAVIOURS = (TAKEOFF, LAND, RTL, MISSION, OFFBOARD, GUIDED)
_MANUAL_INPUT_MODES = (
    "MANUAL",
    "ACRO",
    "STABILIZED",
    "STABILIZE",
    "ALT_HOLD",
    "ALTCTL",
    "POSCTL",
    "POSHOLD",
    "LOITER",
)
_FLYING_ALT_M = 0.5  # ArduCopter's land_complete clears once a take-off has really left the ground


@dataclass(eq=False)
class Modes(Handler):
    """The mode state machine and what each mode asks of the vehicle's velocity controller."""

    vehicle: VehicleParams
    streams: Streams
    battery: Battery
    # injected fault: modes (autopilot names) the autopilot will not enter
    refused: set[str] = field(default_factory=set)

    def set_mode(self, spec: ModeSpec) -> None:
        if spec.name == self.state.mode.name:
            return
        log.info("%s mode %s -> %s at t=%.2f s", self.p.name, self.state.mode.name, spec.name,
                 self.state.sim_time_s)
        self.state.mode = spec
        if self.p.heartbeat_on_mode_change:
            # ArduPilot (since 2019, PR 11659); PX4 only beats at its stream rate
            self.streams.send_heartbeat_now()
        self.state.hold_point = None
        self.state.rtl_phase = "climb"
        self.state.rtl_climb_point = None
        if spec.behaviour != TAKEOFF:
            self.state.takeoff_down_m = None
        if self.p.name == ARDUPILOT and spec.behaviour == GUIDED:
            self.state.target = None  # GUIDED starts by holding where it is
            self.state.guided_timed_out = False

    def refusal(self, spec: ModeSpec) -> str:
        px4 = self.p.name == PX4
        if spec.name in self.refused:
            return f"Switching to {spec.name} is currently not available" if px4 else "Flight mode change failed"
        # ArduCopter lets a disarmed vehicle enter any mode and leaves it to the arming checks; PX4 checks now.
        if spec.needs_position and not self.state.position_valid and (px4 or self.state.truth.armed):
            return (
                f"Switching to {spec.name} is currently not available" if px4 else "Flight mode change failed"
            )
        if spec.behaviour == MISSION:
            return "Mission rejected: no mission" if px4 else "Flight mode change failed: no mission"
        if spec.behaviour == OFFBOARD and not self.offboard_signal_ok():
            return "Switching to Offboard is currently not available"
        if spec.behaviour == TAKEOFF and not self.state.truth.armed:
            return "Takeoff denied: disarmed"
        return ""

    def request(self, spec: ModeSpec) -> tuple[int, str]:
        if spec.name == self.state.mode.name:
            return ACCEPTED, ""
        refusal = self.refusal(spec)
        if refusal:
            return (DENIED if self.p.name == PX4 else FAILED), refusal
        self.set_mode(spec)
        return ACCEPTED, ""

    def request_custom(self, base_mode: int, custom_mode: int) -> tuple[int, str]:
        if not base_mode & mav.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
            return UNSUPPORTED, ""
        spec = self.p.mode_by_custom(custom_mode)
        if spec is None:
            return (DENIED if self.p.name == PX4 else FAILED), "Flight mode change failed"
        return self.request(spec)

    def offboard_signal_ok(self) -> bool:
        return (self.state.sim_time_s - self.state.last_setpoint_s) <= self.params.get(
            "COM_OF_LOSS_T"
        ) and self.state.target is not None

    def failsafes(self, t: float) -> None:
        behaviour = self.state.mode.behaviour
        if self.p.name == PX4 and behaviour == OFFBOARD and not self.offboard_signal_ok():
            self.offboard_lost()
        target = self.state.target
        if (
            self.p.name == ARDUPILOT
            and behaviour == GUIDED
            and target is not None
            and target.has_velocity
            and not self.state.guided_timed_out
            and t - target.time_s > self.params.get("GUID_TIMEOUT")
        ):
            self.state.guided_timed_out = True  # GUIDED_POSVEL_TIMEOUT: velocity goes to zero
            self.state.hold_point = None
            log.info("GUIDED velocity target timed out at t=%.2f s", t)
        self.battery.check()

    def offboard_lost(self) -> None:
        """PX4's offboard-loss failsafe (COM_OF_LOSS_T passed). The simulator has no RC, so PX4 skips
        COM_OBL_RC_ACT and takes the RC-loss action NAV_RCL_ACT (real SITL: straight to Return, climbing)."""
        action = int(self.params.get("NAV_RCL_ACT"))
        if action == 2 and self.state.home_valid:
            spec, what = self.p.mode("AUTO.RTL"), "Return"
        elif action == 3:
            spec, what = self.p.mode("AUTO.LAND"), "Land"
        else:
            spec, what = self.p.mode(self.p.hold_mode), "Hold"
        self.streams.statustext(mav.MAV_SEVERITY_CRITICAL, f"Failsafe activated: offboard signal lost, {what}")
        self.set_mode(spec)
        if spec.behaviour == RTL:
            rtl_alt = self.params.get("RTL_RETURN_ALT")
            self.streams.statustext(mav.MAV_SEVERITY_INFO, f"RTL: start return at {rtl_alt:.0f} m above home")

    def base_mode(self) -> int:
        base = mav.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
        if self.state.truth.armed:
            base |= mav.MAV_MODE_FLAG_SAFETY_ARMED
        behaviour = self.state.mode.behaviour
        if self.state.mode.needs_position or behaviour != HOLD:
            base |= mav.MAV_MODE_FLAG_STABILIZE_ENABLED
        if behaviour in _AUTO_BEHAVIOURS or self.state.mode.name.startswith("AUTO."):
            base |= mav.MAV_MODE_FLAG_GUIDED_ENABLED | mav.MAV_MODE_FLAG_AUTO_ENABLED
        if self.state.mode.name in _MANUAL_INPUT_MODES:
            base |= mav.MAV_MODE_FLAG_MANUAL_INPUT_ENABLED
        return base

    def active_behaviour(self) -> str:
        behaviour = self.state.mode.behaviour
        if self.p.name == ARDUPILOT and behaviour == GUIDED and self.state.takeoff_down_m is not None:
            return TAKEOFF
        return behaviour

    def landed_state(self) -> int:
        if not self.state.truth.in_air:
            return mav.MAV_LANDED_STATE_ON_GROUND
        behaviour = self.active_behaviour()
        if behaviour == TAKEOFF:
            return mav.MAV_LANDED_STATE_TAKEOFF
        if behaviour == LAND or (behaviour == RTL and self.state.rtl_phase == "land"):
            return mav.MAV_LANDED_STATE_LANDING
        return mav.MAV_LANDED_STATE_IN_AIR

    def velocity_target(self) -> VelocityTarget:
        t = self.state.truth
        if not t.armed:
            return VelocityTarget()
        behaviour = self.active_behaviour()
        if behaviour == TAKEOFF and self.state.takeoff_down_m is not None:
            hp = self.state.hold_point or (t.north_m, t.east_m, self.state.takeoff_down_m)
            self.state.hold_point = (hp[0], hp[1], self.state.takeoff_down_m)
            return self.goto(self.state.hold_point, self.cruise_m_s(), (self.climb_speed_m_s(), 1.0))
        if behaviour == LAND or (behaviour == RTL and self.state.rtl_phase == "land"):
            horizontal = self.hold_target(horizontal_only=True)  # brake, then hold where it stopped
            return replace(horizontal, vd_m_s=self.land_speed_m_s())
        if behaviour == RTL:
            return self.rtl_target()
        if behaviour == OFFBOARD or (behaviour == GUIDED and self.p.name == ARDUPILOT):
            if self.state.target is None:
                return self.hold_target()
            if behaviour == GUIDED and not self.state.flying:
                # ArduCopter does not take off on a target (land_complete keeps the motors down): it needs
                # NAV_TAKEOFF, and a target arriving early in a take-off cancels it, so the vehicle settles back.
                return VelocityTarget(vd_m_s=self.land_speed_m_s() if t.in_air else 0.0)
            if self.state.guided_timed_out:
                return self.hold_target()
            return self.track_target(self.state.target)
        return self.hold_target()

    def hold_target(self, horizontal_only: bool = False) -> VelocityTarget:
        t = self.state.truth
        if self.state.hold_point is None:
            if not t.in_air:
                self.state.hold_point = (t.north_m, t.east_m, 0.0)
            elif math.hypot(t.vn_m_s, t.ve_m_s) < _HOLD_CAPTURE_SPEED_M_S and (
                horizontal_only or abs(t.vd_m_s) < _HOLD_CAPTURE_SPEED_M_S
            ):
                self.state.hold_point = (t.north_m, t.east_m, t.down_m)
            else:
                return VelocityTarget()  # brake first
        return self.goto(self.state.hold_point, self.cruise_m_s())

    def goto(
        self,
        point: tuple[float, float, float],
        speed_m_s: float,
        vd_limit: tuple[float, float] | None = None,
        yaw_rate_deg_s: float = 0.0,
    ) -> VelocityTarget:
        vmax = self.vehicle.max_vertical_speed_m_s
        up, down = vd_limit or (vmax, vmax)
        return control.goto(self.state.truth, point, speed_m_s, up, down, yaw_rate_deg_s)

    def cruise_m_s(self) -> float:
        if self.p.name == PX4:
            return self.params.get("MPC_XY_CRUISE")
        return self.params.get("WPNAV_SPEED") / 100.0

    def land_speed_m_s(self) -> float:
        # Both descend faster high up and at the final landing speed below 10 m (PX4 MPC_LAND_ALT1,
        # ArduCopter LAND_ALT_LOW).
        high = self.state.truth.altitude_m > 10.0
        if self.p.name == PX4:
            return self.params.get("MPC_Z_VEL_MAX_DN" if high else "MPC_LAND_SPEED")
        if high:
            fast_cm_s = self.params.get("LAND_SPEED_HIGH") or self.params.get("WPNAV_SPEED_DN")
            return fast_cm_s / 100.0
        return self.params.get("LAND_SPEED") / 100.0

    def climb_speed_m_s(self) -> float:
        """Take-off climb rate, ramped up from zero as both autopilots do (PX4 MPC_TKO_RAMP_T, ArduCopter
        WPNAV_ACCEL_Z)."""
        elapsed_s = self.state.sim_time_s - self.state.takeoff_started_s
        if self.p.name == PX4:
            full = self.params.get("MPC_TKO_SPEED")
            ramp_s = self.params.get("MPC_TKO_RAMP_T")
        else:
            full = self.params.get("WPNAV_SPEED_UP") / 100.0
            ramp_s = full / max(0.1, self.params.get("WPNAV_ACCEL_Z") / 100.0)
        return full if ramp_s <= 0 else max(0.1, full * min(1.0, elapsed_s / ramp_s))

    def track_target(self, tg: control.Target) -> VelocityTarget:
        return control.track(self.state.truth, tg)

    def rtl_target(self) -> VelocityTarget:
        t = self.state.truth
        rtl_alt = (
            self.params.get("RTL_RETURN_ALT") if self.p.name == PX4 else self.params.get("RTL_ALT") / 100.0
        )
        if self.state.rtl_phase == "climb":
            if not t.in_air:
                self.state.rtl_phase = "land"
                return VelocityTarget()
            if t.altitude_m >= rtl_alt - 0.3 or math.hypot(t.north_m, t.east_m) < 1.0:
                self.state.rtl_phase = "return"
                self.state.rtl_climb_point = None
            else:
                # climb over the point where the return began (the vehicle brakes, then comes back to it)
                if self.state.rtl_climb_point is None:
                    self.state.rtl_climb_point = (t.north_m, t.east_m)
                point = (self.state.rtl_climb_point[0], self.state.rtl_climb_point[1], -rtl_alt)
                return self.goto(point, self.cruise_m_s())
        if self.state.rtl_phase == "return":
            cruise_alt = max(t.altitude_m, min(rtl_alt, t.altitude_m))
            if math.hypot(t.north_m, t.east_m) < 0.5 and math.hypot(t.vn_m_s, t.ve_m_s) < 0.3:
                self.state.rtl_phase = "land"
                self.state.hold_point = (0.0, 0.0, 0.0)
                return VelocityTarget()
            return self.goto((0.0, 0.0, -cruise_alt), self.cruise_m_s())
        return VelocityTarget()

    def after_step(self, dt: float) -> None:
        t = self.state.truth
        if not t.armed:
            return
        if t.in_air:
            self.state.airborne_since_arm = True
            self.state.ground_time_s = 0.0
            if t.altitude_m > _FLYING_ALT_M:
                self.state.flying = True
        else:
            self.state.ground_time_s += dt
            self.state.flying = False
        behaviour = self.active_behaviour()
        # take-off finished
        if (
            behaviour == TAKEOFF
            and self.state.takeoff_down_m is not None
            and t.down_m <= self.state.takeoff_down_m + 0.2
        ):
            if self.p.name == PX4:
                self.streams.statustext(mav.MAV_SEVERITY_INFO, "Takeoff complete")
                point = (t.north_m, t.east_m, self.state.takeoff_down_m)
                self.set_mode(self.p.mode(self.p.hold_mode))
                self.state.hold_point = point
            else:
                self.state.hold_point = (t.north_m, t.east_m, self.state.takeoff_down_m)
                self.state.takeoff_down_m = None
            return
        # landing and automatic disarm
        landing = behaviour == LAND or (behaviour == RTL and self.state.rtl_phase == "land")
        if t.in_air:
            return
        if self.p.name == PX4:
            limit = (
                self.params.get("COM_DISARM_LAND") + _LAND_DETECT_S
                if self.state.airborne_since_arm
                else self.params.get("COM_DISARM_PRFLT")
            )
            if limit > 0 and self.state.ground_time_s >= limit and behaviour != TAKEOFF:
                self.disarm(
                    "Disarmed by landing"
                    if self.state.airborne_since_arm
                    else "Disarmed by auto preflight disarming"
                )
        else:
            limit = _LAND_DETECT_S if landing else self.params.get("DISARM_DELAY")
            if limit > 0 and self.state.ground_time_s >= limit and behaviour != TAKEOFF:
                self.disarm("Disarming motors")

    def disarm(self, reason: str) -> None:
        self.state.truth = replace(
            self.state.truth, armed=False, vn_m_s=0.0, ve_m_s=0.0, vd_m_s=0.0, yaw_rate_deg_s=0.0
        )
        self.state.takeoff_down_m = None
        self.state.hold_point = None
        self.state.ground_time_s = 0.0
        if self.p.name == ARDUPILOT and self.state.mode.behaviour == GUIDED:
            self.state.target = None
        self.streams.statustext(mav.MAV_SEVERITY_INFO, reason)


__all__ = ["Modes"]
