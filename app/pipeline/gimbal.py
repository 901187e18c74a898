"""The gimbal half of the control step: the camera model the controller sees (the gimbal's reported pitch
instead of the fixed mount) and the pitch setpoint that keeps the target vertically centred (flight.control.gimbal),
handed to the link. Without a gimbal (none found, `gimbal.enabled: off`, or one that stopped reporting) the
fixed-mount camera applies and nothing is sent; every change between the two is logged as an event.
"""
from __future__ import annotations

import logging
import math
from typing import Any

from flight.control import gimbal as gb
from flight.control.controller import EngageRefused
from flight.control.types import CameraModel, Observation, VehicleState

log = logging.getLogger(__name__)


class GimbalLoop:
    """Gimbal control state of one pipeline; `step()` runs after each controller step (same lock)."""

    def __init__(self, config: gb.GimbalConfig, camera: CameraModel, link: Any, flog: Any,
                 score_threshold: float) -> None:
        self.config = config
        self.camera = camera
        self.link = link
        self.flog = flog
        self.score_threshold = score_threshold
        self.state = gb.GimbalState()
        self.active = False  # commanding the gimbal now
        self.steps = 0

    def info(self) -> gb.GimbalInfo | None:
        return None if self.config.enabled == "off" else getattr(self.link, "gimbal", None)

    def camera_for(self, vehicle: VehicleState) -> CameraModel:
        """The camera model of this step: through the gimbal's reported attitude while one is used."""
        if self.config.enabled == "off":
            return self.camera
        return gb.camera_through_gimbal(self.camera, vehicle)

    def check_engage(self) -> None:
        """`enabled: on` refuses to follow without a gimbal manager (EngageRefused names it)."""
        if self.config.enabled == "on" and self.info() is None:
            raise EngageRefused("cannot lock on: gimbal.enabled is 'on' but the link found no gimbal manager "
                                "(GIMBAL_MANAGER_INFORMATION); allowed without one: 'auto' or 'off'")

    def reset(self) -> None:
        self.state = gb.GimbalState()

    def step(self, obs: Observation | None, vehicle: VehicleState, now_s: float) -> gb.GimbalCmd | None:
        """Step the pitch control and hand the setpoint to the link; None when no gimbal is commanded."""
        info = self.info()
        usable = info is not None and gb.gimbal_active(vehicle)
        cmd = None
        if usable:
            self.state, cmd = gb.gimbal_step(self.state, obs, vehicle, self.camera, self.config,
                                             gb.pitch_limits(self.config, info), now_s, self.score_threshold)
            usable = bool(self.link.send_gimbal(cmd))
        if usable != self.active:
            self.active = usable
            why = "gimbal commanded" if usable else "fixed-mount behaviour: no gimbal attitude or control"
            (log.info if usable else log.warning)("gimbal: %s", why)
            self.flog.write({"type": "event", "t_s": now_s, "event": "gimbal_on" if usable else "gimbal_off",
                             "reason": why})
        if not usable:
            return None
        self.steps += 1
        return cmd

    def summary(self) -> dict[str, Any]:
        pitch = self.state.setpoint_pitch_deg
        return {"gimbal_enabled": self.config.enabled, "gimbal_found": self.info() is not None,
                "gimbal_steps": self.steps, "gimbal_last_pitch_deg": pitch if math.isfinite(pitch) else None}


__all__ = ["GimbalLoop"]
