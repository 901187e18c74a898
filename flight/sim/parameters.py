"""The MAVLink parameter protocol of the simulated autopilot: PARAM_REQUEST_LIST, PARAM_REQUEST_READ (by index or
name) and PARAM_SET, each change announced on every link; ArduPilot's SR0_* rates apply at once.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass

from pymavlink.dialects.v20 import ardupilotmega as mav

from flight.sim.params import ParamStore
from flight.sim.streams import Link, Streams

log = logging.getLogger(__name__)


def param_name(raw) -> str:
    """A PARAM_* message's param_id as text (NUL-padded bytes or str on the wire)."""
    if isinstance(raw, bytes):
        raw = raw.decode("ascii", errors="replace")
    return raw.split("\x00", 1)[0].strip()


@dataclass(eq=False)
class ParamProtocol:
    """Serves the parameter store over every link."""

    params: ParamStore
    streams: Streams

    def send(self, link: Link, entry) -> None:
        link.encoder.send(
            mav.MAVLink_param_value_message(
                entry.name.encode(),
                self.params.wire_value(entry),
                entry.param_type,
                len(self.params),
                entry.index,
            )
        )

    def request_list(self, link: Link) -> None:
        for entry in self.params.entries():
            self.send(link, entry)

    def request_read(self, link: Link, msg) -> None:
        pid = param_name(msg.param_id)
        # param_index -1 means "by name"; otherwise the index wins (MAVLink parameter protocol)
        entry = self.params.entry_at(msg.param_index) if msg.param_index >= 0 else None
        entry = entry or self.params.entry(pid)
        if entry is not None:
            self.send(link, entry)

    def set(self, msg) -> None:
        name = param_name(msg.param_id)
        entry = self.params.set_from_wire(name, msg.param_value)
        if entry is None:
            log.info("PARAM_SET %r ignored (unknown parameter or bad value)", name)
            return
        log.info("param %s = %g", name, entry.value)
        for other in list(self.streams.links.values()):  # the autopilot announces a change on every link
            self.send(other, entry)
        if name.startswith("SR0_"):
            for other in list(self.streams.links.values()):
                self.streams.apply_sr_params(other, only_defaults=True)  # SET_MESSAGE_INTERVAL choices stay


__all__ = ["ParamProtocol", "param_name"]
