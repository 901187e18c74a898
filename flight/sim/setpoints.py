"""Setpoints of the simulated autopilot: SET_POSITION_TARGET_LOCAL_NED / _GLOBAL_INT decoded per personality
(frames, type masks, what PX4 keeps outside OFFBOARD and what ArduPilot accepts only in GUIDED), and the record
of every setpoint received, which the tests read back.
"""

from __future__ import annotations

import logging
import time
from collections import deque
from dataclasses import dataclass, field
from typing import NamedTuple

from flight.sim import control
from flight.sim.config import SimConfig
from flight.sim.personality import ARDUPILOT, GUIDED, OFFBOARD, PX4, Personality
from flight.sim.state import SimState

log = logging.getLogger(__name__)


class SetpointRecord(NamedTuple):
    """A received SET_POSITION_TARGET_* message: when it arrived and what it said."""

    sim_time_s: float
    wall_time_s: float  # time.monotonic() when the autopilot processed it
    frame: int  # MAV_FRAME_*
    fields: (
        dict  # type_mask and the fields not ignored by it (x, y, z, vx, vy, vz, yaw, yaw_rate, lat, lon, alt)
    )


@dataclass(eq=False)
class Setpoints:
    """Turns setpoint messages into the shared state's target; keeps the last 20,000 as `records` (bounded)."""

    state: SimState
    p: Personality  # the autopilot being simulated (identity, modes, parameters, streams)
    config: SimConfig
    records: deque[SetpointRecord] = field(default_factory=lambda: deque(maxlen=20_000))  # the newest ~11 min at 30 Hz
    _warned_frames: set[int] = field(default_factory=set, init=False)  # frames already logged as ignored

    def handle(self, msg) -> None:
        frame = msg.coordinate_frame
        mask = msg.type_mask
        fields: dict[str, float] = {"type_mask": mask}
        is_global = msg.get_type() == "SET_POSITION_TARGET_GLOBAL_INT"
        names = ("lat_int", "lon_int", "alt") if is_global else ("x", "y", "z")
        for i, name in enumerate(names):
            if not mask & (1 << i):
                fields[name] = getattr(msg, name)
        for i, name in enumerate(("vx", "vy", "vz")):
            if not mask & (1 << (3 + i)):
                fields[name] = msg.vx if i == 0 else (msg.vy if i == 1 else msg.vz)
        if not mask & control.IGNORE_YAW:
            fields["yaw"] = msg.yaw
        if not mask & control.IGNORE_YAW_RATE:
            fields["yaw_rate"] = msg.yaw_rate
        self.records.append(SetpointRecord(self.state.sim_time_s, time.monotonic(), frame, fields))

        target = self.decode(msg, is_global)
        if target is None:
            if frame not in self._warned_frames:
                self._warned_frames.add(frame)
                log.warning("%s ignores SET_POSITION_TARGET in frame %d", self.p.name, frame)
            return
        self.state.last_setpoint_s = self.state.sim_time_s
        behaviour = self.state.mode.behaviour
        if behaviour == OFFBOARD or behaviour == GUIDED or self.p.name == PX4:
            # PX4 keeps the latest offboard setpoint even outside OFFBOARD (needed to switch in);
            # ArduPilot acts on targets only in GUIDED, where one cancels a take-off still under way.
            if self.p.name == ARDUPILOT:
                if behaviour != GUIDED:
                    return
                self.state.takeoff_down_m = None
                self.state.guided_timed_out = False
            if behaviour in (OFFBOARD, GUIDED):
                self.state.hold_point = None  # a later hold brakes and holds where the vehicle is then
            self.state.target = target

    def decode(self, msg, is_global: bool) -> control.Target | None:
        if is_global:
            home = (self.config.home_lat_deg, self.config.home_lon_deg, self.config.home_alt_m)
            return control.decode_global(
                msg.coordinate_frame,
                msg.type_mask,
                msg.lat_int,
                msg.lon_int,
                msg.alt,
                (msg.vx, msg.vy, msg.vz),
                msg.yaw,
                msg.yaw_rate,
                home,
                self.state.sim_time_s,
            )
        if msg.coordinate_frame not in self.p.local_setpoint_frames:
            return None
        return control.decode_local(
            msg.coordinate_frame,
            msg.type_mask,
            (msg.x, msg.y, msg.z),
            (msg.vx, msg.vy, msg.vz),
            msg.yaw,
            msg.yaw_rate,
            self.state.truth,
            self.state.sim_time_s,
            yaw_relative_in_body=self.p.name == ARDUPILOT,
        )


__all__ = ["SetpointRecord", "Setpoints"]
