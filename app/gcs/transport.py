"""Byte transports for the camera component's own ground-station link: UDP (listen or send) and TCP (server or
client), each delivering (peer, bytes) so that every peer gets its own MAVLink parser.

URLs follow pymavlink's forms: `udpin:HOST:PORT` (listen; replies go to every peer heard in the last 30 s),
`udpout:HOST:PORT` (send there, e.g. QGroundControl on 14550), `tcpin:HOST:PORT` (server), `tcp:HOST:PORT` (client).
"""
from __future__ import annotations

import errno
import ipaddress
import logging
import select
import socket
import time
from dataclasses import dataclass

from app.errors import GcsConfigError, GcsError

log = logging.getLogger(__name__)

SCHEMES = ("udpin", "udpout", "tcpin", "tcp")
UDP_PEER_EXPIRY_S = 30.0
MAX_TCP_CLIENTS = 8
_RECV_BYTES = 65535
_TCP_SEND_TIMEOUT_S = 0.2


@dataclass(frozen=True)
class LinkUrl:
    scheme: str
    host: str
    port: int


def parse_url(url: str) -> LinkUrl:
    """Parse `SCHEME:HOST:PORT`; raises GcsConfigError naming the URL and the allowed forms."""
    parts = url.split(":") if isinstance(url, str) else []
    allowed = "allowed udpin:HOST:PORT, udpout:HOST:PORT, tcpin:HOST:PORT, tcp:HOST:PORT"
    if len(parts) != 3 or parts[0] not in SCHEMES:
        raise GcsConfigError(f"gcs url {url!r} is not understood; {allowed}")
    scheme, host, port_text = parts
    try:
        port = int(port_text)
    except ValueError as exc:
        raise GcsConfigError(f"gcs url {url!r}: port {port_text!r} is not a number; allowed 0..65535") from exc
    if not 0 <= port <= 65535 or (port == 0 and scheme in ("udpout", "tcp")):
        raise GcsConfigError(f"gcs url {url!r}: port {port} out of range; allowed 1..65535 (0 only to listen)")
    if host != "localhost":
        try:
            ipaddress.ip_address(host)
        except ValueError as exc:
            raise GcsConfigError(f"gcs url {url!r}: host {host!r} is not an IP address") from exc
    return LinkUrl(scheme, host, port)


class Transport:
    """Base: `recv(timeout_s)` -> list of (peer, bytes); `send(bytes)` to every current peer; `close()`."""

    name: str = "?"
    datagram: bool = False  # True: every datagram holds whole MAVLink packets (UDP), so a parse never spans two

    def recv(self, timeout_s: float) -> list[tuple[object, bytes]]:  # pragma: no cover - interface
        raise NotImplementedError

    def send(self, data: bytes) -> None:  # pragma: no cover - interface
        raise NotImplementedError

    def close(self) -> None:  # pragma: no cover - interface
        raise NotImplementedError

    @property
    def local_address(self) -> tuple[str, int]:  # pragma: no cover - interface
        raise NotImplementedError


class UdpTransport(Transport):
    datagram = True

    def __init__(self, url: LinkUrl) -> None:
        self.name = f"{url.scheme}:{url.host}:{url.port}"
        self._listen = url.scheme == "udpin"
        self._sock = socket.socket(socket.AF_INET6 if ":" in url.host else socket.AF_INET, socket.SOCK_DGRAM)
        self._peers: dict[tuple, float] = {}
        try:
            if self._listen:
                self._sock.bind((url.host, url.port))
            else:
                self._target = (url.host, url.port)
                self._peers[self._target] = float("inf")  # udpout: the target is always a peer
        except OSError as exc:
            self._sock.close()
            raise GcsError(f"cannot open MAVLink link {self.name}: {exc.strerror or exc}") from exc
        self._sock.setblocking(False)

    @property
    def local_address(self) -> tuple[str, int]:
        return self._sock.getsockname()[:2]

    def recv(self, timeout_s: float) -> list[tuple[object, bytes]]:
        ready, _, _ = select.select([self._sock], [], [], max(0.0, timeout_s))
        out: list[tuple[object, bytes]] = []
        if not ready:
            return out
        now = time.monotonic()
        for _ in range(64):  # drain what is there, bounded so a flood cannot starve the sender
            try:
                data, addr = self._sock.recvfrom(_RECV_BYTES)
            except (BlockingIOError, InterruptedError):
                break
            except OSError as exc:  # e.g. ICMP port unreachable reported on the next recv
                if exc.errno not in (errno.ECONNREFUSED, errno.ECONNRESET):
                    log.debug("udp recv error on %s: %s", self.name, exc)
                break
            if self._listen:
                self._peers[addr] = now
            out.append((("udp", addr), data))
        return out

    def send(self, data: bytes) -> None:
        now = time.monotonic()
        for addr, seen in list(self._peers.items()):
            if now - seen > UDP_PEER_EXPIRY_S:
                del self._peers[addr]
                continue
            try:
                self._sock.sendto(data, addr)
            except OSError as exc:  # a peer gone away must not stop the others
                log.debug("udp send to %s failed: %s", addr, exc)

    def close(self) -> None:
        self._sock.close()


class TcpTransport(Transport):
    """tcpin: a server taking up to MAX_TCP_CLIENTS; tcp: a client that reconnects every second when down."""

    def __init__(self, url: LinkUrl) -> None:
        self.name = f"{url.scheme}:{url.host}:{url.port}"
        self._url = url
        self._server: socket.socket | None = None
        self._clients: dict[socket.socket, object] = {}
        self._next_connect_s = 0.0
        family = socket.AF_INET6 if ":" in url.host else socket.AF_INET
        self._family = family
        if url.scheme == "tcpin":
            server = socket.socket(family, socket.SOCK_STREAM)
            server.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
            try:
                server.bind((url.host, url.port))
                server.listen(MAX_TCP_CLIENTS)
            except OSError as exc:
                server.close()
                raise GcsError(f"cannot open MAVLink link {self.name}: {exc.strerror or exc}") from exc
            server.setblocking(False)
            self._server = server

    @property
    def local_address(self) -> tuple[str, int]:
        if self._server is not None:
            return self._server.getsockname()[:2]
        for sock in self._clients:
            return sock.getsockname()[:2]
        return (self._url.host, 0)

    def _connect_client(self) -> None:
        now = time.monotonic()
        if self._server is not None or self._clients or now < self._next_connect_s:
            return
        self._next_connect_s = now + 1.0
        sock = socket.socket(self._family, socket.SOCK_STREAM)
        sock.settimeout(0.5)
        try:
            sock.connect((self._url.host, self._url.port))
        except OSError as exc:
            sock.close()
            log.debug("tcp connect to %s failed: %s", self.name, exc)
            return
        sock.settimeout(_TCP_SEND_TIMEOUT_S)
        self._clients[sock] = ("tcp", sock.getpeername())
        log.info("MAVLink %s connected", self.name)

    def recv(self, timeout_s: float) -> list[tuple[object, bytes]]:
        self._connect_client()
        watched = list(self._clients) + ([self._server] if self._server is not None else [])
        if not watched:
            time.sleep(min(timeout_s, 0.1))
            return []
        ready, _, _ = select.select(watched, [], [], max(0.0, timeout_s))
        out: list[tuple[object, bytes]] = []
        for sock in ready:
            if sock is self._server:
                try:
                    client, addr = self._server.accept()
                except OSError:
                    continue
                if len(self._clients) >= MAX_TCP_CLIENTS:
                    log.warning("MAVLink %s: refusing client %s (already %d)", self.name, addr, MAX_TCP_CLIENTS)
                    client.close()
                    continue
                client.settimeout(_TCP_SEND_TIMEOUT_S)
                self._clients[client] = ("tcp", addr)
                log.info("MAVLink %s: client %s connected", self.name, addr)
                continue
            try:
                data = sock.recv(_RECV_BYTES)
            except (TimeoutError, BlockingIOError, InterruptedError):
                continue
            except OSError:
                data = b""
            if not data:
                self._drop(sock)
                continue
            out.append((self._clients[sock], data))
        return out

    def _drop(self, sock: socket.socket) -> None:
        peer = self._clients.pop(sock, None)
        sock.close()
        log.info("MAVLink %s: peer %s disconnected", self.name, peer)

    def send(self, data: bytes) -> None:
        for sock in list(self._clients):
            try:
                sock.sendall(data)
            except OSError:  # includes the send timeout: a peer that does not read is dropped, not waited for
                self._drop(sock)

    def close(self) -> None:
        for sock in list(self._clients):
            sock.close()
        self._clients.clear()
        if self._server is not None:
            self._server.close()


def open_transport(url: str) -> Transport:
    parsed = parse_url(url)
    if parsed.scheme.startswith("udp"):
        return UdpTransport(parsed)
    return TcpTransport(parsed)
