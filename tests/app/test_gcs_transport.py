"""The camera component over TCP (server and client) with a pymavlink peer: stream framing across reads,
acks, reconnects."""
from __future__ import annotations

import socket
import time

from pymavlink.dialects.v20 import common as m

from app.gcs.camera_component import CameraComponent
from app.gcs.config import MavlinkConfig
from app.gcs.transport import open_transport
from tests.app.gcs_fakes import FakeControl


def _read_until(sock: socket.socket, parser: m.MAVLink, want: str, timeout_s: float = 5.0):
    sock.settimeout(0.2)
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        try:
            data = sock.recv(65535)
        except TimeoutError:
            continue
        if not data:
            return None
        for msg in parser.parse_buffer(data) or []:
            if msg.get_type() == want:
                return msg
    return None


def _track_bytes() -> bytes:
    gcs = m.MAVLink(None, srcSystem=255, srcComponent=190)
    msg = m.MAVLink_command_long_message(1, 100, m.MAV_CMD_CAMERA_TRACK_RECTANGLE, 0, 0.1, 0.1, 0.4, 0.4, 0, 0, 0)
    return bytes(msg.pack(gcs))


def test_tcp_server_link_handles_split_packets() -> None:
    control = FakeControl()
    component = CameraComponent(control, MavlinkConfig(gcs_url=None))
    transport = open_transport("tcpin:127.0.0.1:0")
    component.add_transport(transport)
    component.start()
    client = socket.create_connection(transport.local_address, timeout=5)
    try:
        data = _track_bytes()
        client.sendall(data[:7])  # a packet split over two TCP segments still parses
        time.sleep(0.1)
        client.sendall(data[7:])
        ack = _read_until(client, m.MAVLink(None), "COMMAND_ACK")
        assert ack is not None and ack.result == m.MAV_RESULT_ACCEPTED
        assert control.status().state == "TRACKING"
    finally:
        client.close()
        component.stop()


def test_tcp_client_link_connects_and_reconnects() -> None:
    server = socket.socket()
    server.bind(("127.0.0.1", 0))
    server.listen(1)
    server.settimeout(5)
    control = FakeControl()
    component = CameraComponent(control, MavlinkConfig(gcs_url=None))
    component.add_transport(open_transport(f"tcp:127.0.0.1:{server.getsockname()[1]}"))
    component.start()
    try:
        peer, _ = server.accept()
        assert _read_until(peer, m.MAVLink(None), "HEARTBEAT") is not None
        peer.close()  # the ground station goes away...
        peer, _ = server.accept()  # ...and the component dials again
        peer.sendall(_track_bytes())
        ack = _read_until(peer, m.MAVLink(None), "COMMAND_ACK")
        assert ack is not None and ack.result == m.MAV_RESULT_ACCEPTED
        peer.close()
    finally:
        component.stop()
        server.close()
