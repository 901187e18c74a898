"""Telemetry streams of the simulated autopilot: one `Link` per peer (its MAVLink encoder, parser and message
schedule), the default rates, ArduPilot's SRn_* parameters and REQUEST_DATA_STREAM, SET/GET_MESSAGE_INTERVAL,
and the messages sent to every link at once (HEARTBEAT on a mode change, STATUSTEXT).
"""

from __future__ import annotations

import logging
from collections.abc import Callable
from dataclasses import dataclass

from pymavlink.dialects.v20 import ardupilotmega as mav

from flight.sim import telemetry
from flight.sim.personality import (
    AP_DATA_STREAM_GROUPS,
    AP_STREAM_GROUP_MESSAGES,
    ARDUPILOT,
    PX4,
)
from flight.sim.state import Handler
from flight.sim.transport import Peer

log = logging.getLogger(__name__)


class Link:
    """One peer with its own MAVLink encoder (sequence numbers), parser and telemetry schedule."""

    def __init__(self, peer: Peer, emit: Callable[[Peer, bytes], None], system_id: int) -> None:
        self.peer = peer
        self.encoder = mav.MAVLink(self, srcSystem=system_id, srcComponent=mav.MAV_COMP_ID_AUTOPILOT1)
        self.parser = mav.MAVLink(None, srcSystem=system_id, srcComponent=mav.MAV_COMP_ID_AUTOPILOT1)
        self.parser.robust_parsing = True
        self._emit = emit
        self.intervals_s: dict[int, float] = {}  # message id -> interval in simulated seconds
        self.next_due_s: dict[int, float] = {}
        self.explicit: set[int] = set()  # set by SET_MESSAGE_INTERVAL / REQUEST_DATA_STREAM for this link

    def write(self, data: bytes) -> None:  # the encoder's "file"
        self._emit(self.peer, bytes(data))

    def set_interval(self, msg_id: int, interval_s: float | None, now_s: float) -> None:
        if interval_s is None or interval_s <= 0:
            self.intervals_s.pop(msg_id, None)
            self.next_due_s.pop(msg_id, None)
            return
        self.intervals_s[msg_id] = interval_s
        self.next_due_s[msg_id] = min(self.next_due_s.get(msg_id, now_s), now_s + interval_s)


def for_me(msg, system_id: int) -> bool:
    """Whether a message is addressed to this autopilot (or broadcast)."""
    ts = getattr(msg, "target_system", 0)
    tc = getattr(msg, "target_component", 0)
    return ts in (0, system_id) and tc in (0, mav.MAV_COMP_ID_AUTOPILOT1)


@dataclass(eq=False)
class Streams(Handler):
    """The per-link telemetry schedule and the broadcasts."""

    links: dict[str, Link]  # peer key -> link, shared with the autopilot's socket side
    snapshot: Callable[[], telemetry.Snapshot]  # what the vehicle reports now

    def producible(self, msg_id: int) -> bool:
        if msg_id == mav.MAVLINK_MSG_ID_EKF_STATUS_REPORT or msg_id == mav.MAVLINK_MSG_ID_POWER_STATUS:
            return self.p.name == ARDUPILOT
        return msg_id in telemetry.BUILDERS

    def apply_default_rates(self, link: Link) -> None:
        now = self.state.sim_time_s
        link.set_interval(mav.MAVLINK_MSG_ID_HEARTBEAT, 1.0, now)
        for msg_id, hz in self.p.default_rates_hz.items():
            link.set_interval(msg_id, 1.0 / hz, now)
        if self.p.name == ARDUPILOT:
            self.apply_sr_params(link, only_defaults=True)

    def apply_sr_params(self, link: Link, only_defaults: bool) -> None:
        # SRn_* rates (Hz) per stream group; SR0 serves every simulated link (one serial port per client).
        for group, msg_ids in AP_STREAM_GROUP_MESSAGES.items():
            hz = self.params.get(f"SR0_{group}")
            for msg_id in msg_ids:
                if only_defaults and msg_id in link.explicit:
                    continue
                if msg_id == mav.MAVLINK_MSG_ID_HEARTBEAT:
                    continue
                link.set_interval(msg_id, 1.0 / hz if hz > 0 else None, self.state.sim_time_s)

    def send_due(self, now_s: float) -> None:
        snap: telemetry.Snapshot | None = None
        built: dict[int, object] = {}
        for link in list(self.links.values()):
            if not link.peer.alive:
                continue
            for msg_id, due in list(link.next_due_s.items()):
                if due > now_s + 1e-9:
                    continue
                interval = link.intervals_s[msg_id]
                link.next_due_s[msg_id] = due + interval if due + interval > now_s else now_s + interval
                if msg_id not in built:
                    if snap is None:
                        snap = self.snapshot()
                    builder = telemetry.BUILDERS.get(msg_id)
                    built[msg_id] = builder(snap) if builder else None
                msg = built[msg_id]
                if msg is not None:
                    link.encoder.send(msg)

    def broadcast(self, msg) -> None:
        for link in list(self.links.values()):
            link.encoder.send(msg)

    def send_heartbeat_now(self) -> None:
        if not self.state.booted:
            return
        self.broadcast(telemetry.heartbeat(self.snapshot()))

    def statustext(self, severity: int, text: str) -> None:
        log.info("STATUSTEXT %s", text)
        if not self.state.booted:
            return
        self.broadcast(mav.MAVLink_statustext_message(severity, text.encode()[:50]))

    def request_data_stream(self, link: Link, msg) -> None:
        """ArduPilot's REQUEST_DATA_STREAM: a rate for a whole group of messages on this link."""
        groups = AP_DATA_STREAM_GROUPS.get(msg.req_stream_id, ())
        hz = msg.req_message_rate if msg.start_stop else 0
        for group in groups:
            for msg_id in AP_STREAM_GROUP_MESSAGES[group]:
                link.explicit.add(msg_id)
                link.set_interval(msg_id, 1.0 / hz if hz > 0 else None, self.state.sim_time_s)

    def cmd_set_interval(self, link: Link, p: list) -> int:
        """MAV_CMD_SET_MESSAGE_INTERVAL: interval in us; -1 stops the message, 0 restores its default rate."""
        msg_id, interval_us = int(p[0]), p[1]
        if not self.producible(msg_id) and msg_id != mav.MAVLINK_MSG_ID_HEARTBEAT:
            return mav.MAV_RESULT_DENIED if self.p.name == PX4 else mav.MAV_RESULT_FAILED
        link.explicit.add(msg_id)
        now = self.state.sim_time_s
        if interval_us < 0:
            link.set_interval(msg_id, None, now)
        elif interval_us == 0:
            hz = self.p.default_rates_hz.get(msg_id, 1.0 if msg_id == mav.MAVLINK_MSG_ID_HEARTBEAT else 0.0)
            link.set_interval(msg_id, 1.0 / hz if hz > 0 else None, now)
        else:
            link.set_interval(msg_id, max(interval_us * 1e-6, 0.002), now)
        return mav.MAV_RESULT_ACCEPTED

    def cmd_get_interval(self, link: Link, p: list) -> int:
        msg_id = int(p[0])
        interval = link.intervals_s.get(msg_id)
        link.encoder.send(
            mav.MAVLink_message_interval_message(msg_id, int(interval * 1e6) if interval else -1)
        )
        return mav.MAV_RESULT_ACCEPTED


__all__ = ["Link", "Streams", "for_me"]
