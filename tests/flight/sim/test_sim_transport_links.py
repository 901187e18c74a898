"""The simulated autopilot's pty (serial stand-in) and tcpout (calls a listening link) transports: address forms
and the pty's byte path and hang-up, without a link or an autopilot loop."""
from __future__ import annotations

import os
import select
import threading

import pytest

from flight.control.types import ConfigError
from flight.sim.transport import Peer, PtyEndpoint, parse_address


@pytest.mark.parametrize(("text", "kind", "port"), [("pty", "pty", 0), ("tcpout:127.0.0.1:5760", "tcpout", 5760),
                                                    ("tcpout://localhost:14550", "tcpout", 14550)])
def test_new_address_forms(text: str, kind: str, port: int) -> None:
    addr = parse_address(text)
    assert (addr.kind, addr.port) == (kind, port)


@pytest.mark.parametrize("text", ["tcpout:127.0.0.1:0", "tcpout:10.0.0.1:5760", "pty:/dev/ttyS0"])
def test_tcpout_needs_a_loopback_port_and_pty_takes_no_device(text: str) -> None:
    with pytest.raises(ConfigError, match="listen"):
        parse_address(text, "listen")


def _read(fd: int, n: int, timeout_s: float = 2.0) -> bytes:
    out = b""
    while len(out) < n:
        ready, _, _ = select.select([fd], [], [], timeout_s)
        if not ready:
            break
        out += os.read(fd, n - len(out))
    return out


def test_pty_carries_bytes_both_ways_and_hangs_up() -> None:
    got: list[bytes] = []
    peers: list[Peer] = []
    gone = threading.Event()
    arrived = threading.Event()

    def on_data(peer: Peer, data: bytes) -> None:
        got.append(data)
        arrived.set()

    ep = PtyEndpoint(on_data, peers.append, lambda p: gone.set())
    ep.start()
    link_fd = os.open(ep.device, os.O_RDWR | os.O_NOCTTY)  # what a link opens as its serial device
    try:
        assert ep.kind == "serial" and ep.device.startswith("/dev/") and len(peers) == 1
        peers[0].send(b"\xfd\x09heartbeat")
        assert _read(link_fd, 11) == b"\xfd\x09heartbeat"  # raw: no echo, no newline translation
        os.write(link_fd, b"\xfe\x00\r\nsetpoint")
        assert arrived.wait(2.0) and b"".join(got) == b"\xfe\x00\r\nsetpoint"
        ep.hang_up()
        assert gone.is_set() and not peers[0].alive
        try:
            after = os.read(link_fd, 1)
        except OSError:  # the cable is gone: the link's next read fails (EIO) or reads end of file
            after = b""
        assert after == b""
        peers[0].send(b"after")  # and the autopilot writing to it is harmless
    finally:
        os.close(link_fd)
        ep.stop()


def test_pty_with_nobody_reading_never_blocks_the_autopilot() -> None:
    peers: list[Peer] = []
    ep = PtyEndpoint(lambda p, d: None, peers.append, lambda p: None)
    try:
        done = threading.Event()

        def flood() -> None:
            for _ in range(2000):
                peers[0].send(b"x" * 256)  # 512 kB into a line nobody reads
            done.set()

        threading.Thread(target=flood, daemon=True).start()
        assert done.wait(5.0) and ep.dropped_writes > 0 and peers[0].alive
    finally:
        ep.stop()
