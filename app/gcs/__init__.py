"""Ground-station integration: the MAVLink camera component (select the target from QGroundControl), video out
(MJPEG over HTTP always, RTP/H.264 when OpenCV has GStreamer) and the web operator page.

The application wires it with one call and stops it on exit::

    from app.gcs import GcsConfig, start_ground_station
    gcs = start_ground_station(control, GcsConfig.from_dict(station.get("gcs")), vehicle_mavlink=conn_or_None)
    ...                       # gcs.web_url, gcs.web_port, gcs.mavlink_address, gcs.rtp_error
    gcs.stop()

`control` implements app.operator.OperatorControl (the pipeline). By default (`gcs.process: true`) the services
run in a process of their own (app/gcs/process.py: statuses and operator calls over pipes, frames through shared
memory), so none of their Python runs on the control loop's interpreter. `vehicle_mavlink` is the vehicle's
pymavlink mavutil connection when the camera component should also answer there (`mavlink.on_vehicle_link: true`,
which needs `gcs.process: false`); the application keeps reading that connection, the component sees its
messages through `message_hooks`.
Raises GcsConfigError / GcsError (with the reason) before anything is left running.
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
