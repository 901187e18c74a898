"""Ground-station integration: the MAVLink camera component (select the target from QGroundControl), video out
(MJPEG over HTTP always, RTP/H.264 when OpenCV has GStreamer) and the web operator page.
More in docs/module_notes.md (app.gcs).
"""
from __future__ import annotations

import logging

from app.gcs.config import GcsConfig, GcsConfigError, GcsError
from app.gcs.process import GroundStationProcess, start_process
from app.gcs.station import GroundStation
from app.operator import OperatorControl

log = logging.getLogger(__name__)

__all__ = ["GcsConfig", "GcsConfigError", "GcsError", "GroundStation", "GroundStationProcess", "start_ground_station"]


def start_ground_station(
    control: OperatorControl, config: GcsConfig, vehicle_mavlink: object | None = None
) -> GroundStation | GroundStationProcess:
    """Start the configured ground-station services against `control`: in a process of their own
    (`gcs.process: true`, app/gcs/process.py) or as threads of this one; see the module docstring."""
    if not isinstance(config, GcsConfig):
        raise GcsConfigError(f"start_ground_station needs a GcsConfig, got {type(config).__name__}")
    if config.process:
        return start_process(control, config)
    from app.gcs.services import (
        start_in_process,  # the web stack and pymavlink: only where the services run here
    )

    return start_in_process(control, config, vehicle_mavlink)
