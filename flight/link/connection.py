"""`connect(url, autopilot, backend, config, **limits) -> FlightLink`: the one way to open a link.

It picks the backend (MAVSDK for PX4 by default, pymavlink for ArduPilot and on request for PX4), checks the
settings that only make sense together, opens the link and waits for the first HEARTBEAT.
"""
from __future__ import annotations

import logging
from typing import Any

from flight.control.checks import check_choice
from flight.control.types import ConfigError
from flight.link.backend import LinkBackend
from flight.link.config import AUTOPILOTS, BACKENDS, DEFAULT_BACKEND, LinkConfig
from flight.link.endpoint import Endpoint, parse_url
from flight.link.mavlink_link import PymavlinkBackend
from flight.link.mavsdk_link import MavsdkBackend
from flight.link.sender import FlightLink

log = logging.getLogger(__name__)


def make_backend(endpoint: Endpoint, autopilot: str, backend: str, config: LinkConfig) -> LinkBackend:
    """Construct (not open) the backend for `autopilot` through `backend`."""
    if backend == "mavsdk":
        return MavsdkBackend(endpoint, autopilot, config)

    return PymavlinkBackend(endpoint, autopilot, config)


def connect(
    url: str,
    autopilot: str = "px4",
    backend: str | None = None,
    config: LinkConfig | None = None,
    **limits: Any,
) -> FlightLink:
    """Open a link to the autopilot at `url` and wait for its first HEARTBEAT.

    backend defaults to "mavsdk" for PX4 and "pymavlink" for ArduPilot; pymavlink also drives PX4. `limits`
    override LinkConfig fields (e.g. `max_forward_m_s=3.0`). Raises BadUrl, ConfigError or LinkTimeout.
    """
    check_choice("link.autopilot", autopilot, AUTOPILOTS)
    backend = backend or DEFAULT_BACKEND[autopilot]
    check_choice("link.backend", backend, BACKENDS)
    cfg = (config or LinkConfig()).with_overrides(**limits) if limits else (config or LinkConfig())
    endpoint = parse_url(url)
    if backend == "mavsdk" and autopilot == "ardupilot" and cfg.ardupilot_hold_mode == "LOITER":
        raise ConfigError(
            "link.ardupilot_hold_mode='LOITER' is not available through mavsdk (its hold is BRAKE); "
            "allowed with backend 'mavsdk': 'BRAKE'; or use backend 'pymavlink'"
        )
    link = FlightLink(make_backend(endpoint, autopilot, backend, cfg), cfg)
    try:
        link.open()
    except BaseException:
        link.close()
        raise
    log.info("connected to %s through %s at %s", autopilot, backend, url)
    return link
