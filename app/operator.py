"""The operator-control seam: what a ground station (web page, MAVLink camera protocol) may ask of a running
pipeline, and what it can read back. The pipeline implements it; `app/gcs/` only consumes it.
"""
from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Protocol, runtime_checkable

import numpy as np


@dataclass(frozen=True)
class OperatorStatus:
    """A snapshot for status panels and CAMERA_TRACKING_IMAGE_STATUS. Normalized boxes are x, y, w, h in 0..1."""

    state: str  # DISCONNECTED, CONNECTED, AWAITING_TARGET, TRACKING, FOLLOWING, LOST, HOLDING, DISENGAGED
    reason: str = ""
    box_norm: tuple[float, float, float, float] | None = None
    score: float | None = None
    flight_mode: str = "UNKNOWN"
    armed: bool = False
    relative_alt_m: float | None = None
    battery_remaining_frac: float | None = None
    link_ok: bool = False
    setpoint_hz: float = 0.0
    fps: float = 0.0
    latency_ms: float | None = None
    frame_width_px: int = 0
    frame_height_px: int = 0
    follow_mode: str = "follow"  # what the next (or the current) follow does: follow | orbit
    extra: dict = field(default_factory=dict)


def flight_figures(vehicle: object, geofence_radius_m: float | None, command: dict | None) -> dict:
    """The status panel's flight figures (JSON-safe, None where unknown): ground speed, horizontal distance from
    home, what is left of the geofence radius, and the velocity command in force (None when nothing is flown).
    `vehicle` is a flight.control.types.VehicleState."""

    def finite(value: float) -> float | None:
        return float(value) if isinstance(value, (int, float)) and math.isfinite(value) else None

    vn, ve, _ = getattr(vehicle, "ned_velocity_m_s", (math.nan,) * 3)
    n, e, _ = getattr(vehicle, "ned_position_m", (math.nan,) * 3)
    home_m = finite(math.hypot(n, e))
    margin = None if geofence_radius_m is None or home_m is None else geofence_radius_m - home_m
    return {"ground_speed_m_s": finite(math.hypot(vn, ve)), "home_distance_m": home_m,
            "geofence_radius_m": geofence_radius_m, "geofence_margin_m": margin,
            "command": None if command is None else {k: finite(v) for k, v in command.items()}}


@runtime_checkable
class OperatorControl(Protocol):
    """Thread-safe: every method may be called from any thread (web server, MAVLink component)."""

    def select_target(self, box_norm: tuple[float, float, float, float]) -> None:
        """Lock on to this box (normalized x, y, w, h) on the newest frame; state goes to TRACKING.

        Raises ValueError naming the problem for a non-finite, empty or out-of-frame box.
        """

    def start_follow(self) -> None:
        """Operator confirmation: TRACKING -> FOLLOWING (engages OFFBOARD / GUIDED). Raises on refusal."""

    def set_follow_mode(self, mode: str) -> None:
        """The follow mode (flight.control.follow_config.FOLLOW_MODES) for the next start_follow. Refused (OperatorRefused)
        while following: stop first, so a mode change is a stop and a start, never a jump in the command;
        ValueError naming the key, the value and what is allowed for an unknown or infeasible mode."""

    def decide_reacquire(self, accept: bool, by: str = "operator") -> None:
        """The operator's answer to the re-acquisition candidate waiting for confirmation
        (`control.follow.lost.reacquire: confirm`; shown in `status().extra["reacquire"]["candidate"]`):
        accept resumes tracking there (and follow, through the start_follow path, after a lost-target hold);
        reject ends the search for this loss. OperatorRefused when no candidate is waiting."""

    def stop_follow(self) -> None:
        """Stop commanding and hold; keeps tracking. Also used for MAV_CMD_CAMERA_STOP_TRACKING with
        `clear_target=True` to drop the target (state back to AWAITING_TARGET)."""

    def clear_target(self) -> None:
        """Forget the target (and stop following if following)."""

    def abort(self) -> None:
        """Safe stop now: zero velocity, then the configured hold. Never re-engages by itself."""

    def status(self) -> OperatorStatus: ...

    def latest_annotated_frame(self) -> np.ndarray | None:
        """The newest annotated BGR frame (what the recording shows), or None before the first frame."""

    def add_status_listener(self, callback: Callable[[OperatorStatus], None]) -> None:
        """Called (from the pipeline's thread) at each processed frame and state change; must not block."""
