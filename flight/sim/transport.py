"""Local links of the simulated autopilot: a UDP port that answers every peer, TCP accepting several clients, a
TCP client that calls a listening ground station (tcpin links), and a pseudo-terminal that stands in for a serial
cable. Raw bytes only: MAVLink parsing, faults and scheduling are the autopilot's. Only 127.0.0.0/8 is ever used.
"""

from __future__ import annotations

import errno
import ipaddress
import logging
import os
import select
import socket
import threading
import time
import tty
from collections.abc import Callable
from dataclasses import dataclass

from flight.control.types import ConfigError

log = logging.getLogger(__name__)

_POLL_S = 0.05  # how often socket threads look at the stop flag (bounds stop() time)


@dataclass(frozen=True)
class Address:
    """A parsed 'udp:HOST:PORT' / 'tcp:HOST:PORT' / 'tcpout:HOST:PORT' / 'pty'."""

    kind: str  # "udp", "tcp" (listen), "tcpout" (connect to a listening client) or "pty" (serial stand-in)
    host: str
    port: int


def _check_loopback(host: str, text: str, key: str) -> str:
    if host == "localhost":
        return "127.0.0.1"
    try:
        ip = ipaddress.ip_address(host)
    except ValueError:
        raise ConfigError(
            f"{key}={text!r}: host {host!r} is not an IP address; allowed: 127.0.0.0/8 or localhost"
        ) from None
    if not ip.is_loopback or ip.version != 4:
        raise ConfigError(f"{key}={text!r}: host {host} is not loopback; allowed: 127.0.0.0/8 or localhost")
    return host


def parse_address(text: str, key: str = "listen") -> Address:
    """'udp:127.0.0.1:14540', 'udpin:...', 'tcp:127.0.0.1:5760', 'tcpin:...', also with '://'; 'tcpout:H:P'
    connects to a client that listens (a link on tcpin); 'pty' serves a new pseudo-terminal. Loopback only."""
    original = text
    if text.strip().lower() in ("pty", "pty:"):
        return Address("pty", "", 0)
    scheme, sep, rest = text.partition(":")
    if not sep:
        raise ConfigError(f"{key}={original!r}: expected udp:HOST:PORT or tcp:HOST:PORT")
    rest = rest.removeprefix("//")
    scheme = scheme.lower()
    kinds = {"udp": "udp", "udpin": "udp", "udpout": "udp", "tcp": "tcp", "tcpin": "tcp", "tcpout": "tcpout"}
    if scheme not in kinds:
        raise ConfigError(
            f"{key}={original!r}: scheme {scheme!r} is unknown; allowed: {', '.join(kinds)}, pty"
        )
    host, sep, port_text = rest.rpartition(":")
    if not sep or not host:
        raise ConfigError(f"{key}={original!r}: expected {scheme}:HOST:PORT")
    try:
        port = int(port_text)
    except ValueError:
        raise ConfigError(f"{key}={original!r}: port {port_text!r} is not a number") from None
    if not 0 <= port <= 65535:
        raise ConfigError(
            f"{key}={original!r}: port {port} is out of range; allowed 0..65535 (0 = ephemeral)"
        )
    if kinds[scheme] == "tcpout" and port == 0:
        raise ConfigError(f"{key}={original!r}: tcpout needs the client's port; allowed 1..65535")
    return Address(kinds[scheme], _check_loopback(host, original, key), port)


class Peer:
    """One remote end: a UDP address that has written to us (or a configured GCS target), or one TCP client."""

    def __init__(self, key: str, sender: Callable[[bytes], None], pushed: bool = False) -> None:
        self.key = key
        self.pushed = (
            pushed  # a configured GCS target (telemetry pushed unasked), not a client that called in
        )
        self._sender = sender
        self.alive = True
        self.created_wall_s = time.monotonic()
        self.last_heard_wall_s: float | None = None

    def send(self, data: bytes) -> None:
        if not self.alive:
            return
        try:
            self._sender(data)
        except OSError as exc:  # a vanished client must not take the autopilot down
            log.debug("send to %s failed: %s", self.key, exc)

    def __repr__(self) -> str:
        return f"Peer({self.key})"


DataHandler = Callable[[Peer, bytes], None]
PeerHandler = Callable[[Peer], None]


class UdpEndpoint:
    """A bound UDP socket. Every address that sends us a datagram becomes a peer; `push_to` adds fixed peers."""

    def __init__(
        self,
        host: str,
        port: int,
        on_data: DataHandler,
        on_peer: PeerHandler,
        push_to: list[tuple[str, int]] | None = None,
    ) -> None:
        self._sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self._sock.bind((host, port))
        self.address = self._sock.getsockname()
        self._on_data = on_data
        self._on_peer = on_peer
        self._peers: dict[tuple[str, int], Peer] = {}
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name=f"sim-udp-{self.address[1]}", daemon=True)
        for target in push_to or []:
            self._peer_for(target, pushed=True)

    @property
    def kind(self) -> str:
        return "udp"

    def _peer_for(self, addr: tuple[str, int], pushed: bool = False) -> Peer:
        with self._lock:
            peer = self._peers.get(addr)
            if peer is not None:
                return peer
            peer = Peer(
                f"udp:{addr[0]}:{addr[1]}", lambda data, a=addr: self._sock.sendto(data, a), pushed=pushed
            )
            self._peers[addr] = peer
        self._on_peer(peer)
        return peer

    def start(self) -> None:
        self._thread.start()

    def _run(self) -> None:
        while not self._stop.is_set():
            try:
                ready, _, _ = select.select([self._sock], [], [], _POLL_S)
                if not ready:
                    continue
                data, addr = self._sock.recvfrom(65535)
            except OSError as exc:
                if self._stop.is_set():
                    return
                log.debug("udp recv: %s", exc)  # e.g. ICMP port unreachable reported on Linux
                continue
            peer = self._peer_for(addr)
            peer.last_heard_wall_s = time.monotonic()
            self._on_data(peer, data)

    def stop(self) -> None:
        self._stop.set()
        if self._thread.is_alive():
            self._thread.join(timeout=2.0)
        for peer in list(self._peers.values()):
            peer.alive = False
        self._sock.close()


class TcpEndpoint:
    """A listening TCP socket; each accepted client is its own peer and stream."""

    def __init__(
        self, host: str, port: int, on_data: DataHandler, on_peer: PeerHandler, on_gone: PeerHandler
    ) -> None:
        self._sock = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        self._sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        self._sock.bind((host, port))
        self._sock.listen(8)
        self.address = self._sock.getsockname()
        self._on_data = on_data
        self._on_peer = on_peer
        self._on_gone = on_gone
        self._stop = threading.Event()
        self._clients: list[tuple[socket.socket, Peer, threading.Thread]] = []
        self._lock = threading.Lock()
        self._thread = threading.Thread(
            target=self._accept_loop, name=f"sim-tcp-{self.address[1]}", daemon=True
        )

    @property
    def kind(self) -> str:
        return "tcp"

    def start(self) -> None:
        self._thread.start()

    def _accept_loop(self) -> None:
        while not self._stop.is_set():
            try:
                ready, _, _ = select.select([self._sock], [], [], _POLL_S)
                if not ready:
                    continue
                conn, addr = self._sock.accept()
            except OSError:
                if self._stop.is_set():
                    return
                continue
            conn.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
            send_lock = threading.Lock()

            def sender(data: bytes, c: socket.socket = conn, lk: threading.Lock = send_lock) -> None:
                with lk:
                    c.sendall(data)

            peer = Peer(f"tcp:{addr[0]}:{addr[1]}", sender)
            thread = threading.Thread(
                target=self._client_loop, args=(conn, peer), name=f"sim-tcp-client-{addr[1]}", daemon=True
            )
            with self._lock:
                self._clients.append((conn, peer, thread))
            log.info("tcp client %s connected", peer.key)
            self._on_peer(peer)
            thread.start()

    def _client_loop(self, conn: socket.socket, peer: Peer) -> None:
        try:
            while not self._stop.is_set():
                ready, _, _ = select.select([conn], [], [], _POLL_S)
                if not ready:
                    continue
                data = conn.recv(65535)
                if not data:
                    break
                peer.last_heard_wall_s = time.monotonic()
                self._on_data(peer, data)
        except OSError as exc:
            log.debug("tcp client %s: %s", peer.key, exc)
        finally:
            peer.alive = False
            try:
                conn.close()
            except OSError:
                pass
            if not self._stop.is_set():
                log.info("tcp client %s disconnected", peer.key)
            self._on_gone(peer)

    def stop(self) -> None:
        self._stop.set()
        if self._thread.is_alive():
            self._thread.join(timeout=2.0)
        with self._lock:
            clients = list(self._clients)
        for conn, peer, thread in clients:
            peer.alive = False
            try:
                conn.shutdown(socket.SHUT_RDWR)
            except OSError:
                pass
            thread.join(timeout=2.0)
        self._sock.close()


class TcpClientEndpoint:
    """Connects to a ground station that listens (a link on tcpin://), retrying until it does; one peer per
    connection, and a new connection attempt when it ends (as ArduPilot SITL's tcpclient does)."""

    def __init__(
        self, host: str, port: int, on_data: DataHandler, on_peer: PeerHandler, on_gone: PeerHandler
    ) -> None:
        self.address = (host, port)
        self._on_data = on_data
        self._on_peer = on_peer
        self._on_gone = on_gone
        self._stop = threading.Event()
        self._sock: socket.socket | None = None
        self._thread = threading.Thread(target=self._run, name=f"sim-tcpout-{port}", daemon=True)

    @property
    def kind(self) -> str:
        return "tcpout"

    def start(self) -> None:
        self._thread.start()

    def _run(self) -> None:
        while not self._stop.is_set():
            sock = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
            sock.settimeout(0.5)
            try:
                sock.connect(self.address)
            except OSError:
                sock.close()
                self._stop.wait(0.1)  # nobody listens yet
                continue
            sock.settimeout(None)
            sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
            self._sock = sock
            lock = threading.Lock()

            def sender(data: bytes, c: socket.socket = sock, lk: threading.Lock = lock) -> None:
                with lk:
                    c.sendall(data)

            local = sock.getsockname()
            peer = Peer(f"tcpout:{self.address[0]}:{self.address[1]}<-{local[1]}", sender)
            log.info("connected to %s:%d", *self.address)
            self._on_peer(peer)
            try:
                while not self._stop.is_set():
                    ready, _, _ = select.select([sock], [], [], _POLL_S)
                    if not ready:
                        continue
                    data = sock.recv(65535)
                    if not data:
                        break
                    peer.last_heard_wall_s = time.monotonic()
                    self._on_data(peer, data)
            except OSError as exc:
                log.debug("tcpout %s: %s", peer.key, exc)
            finally:
                peer.alive = False
                self._sock = None
                sock.close()
                self._on_gone(peer)

    def stop(self) -> None:
        self._stop.set()
        sock = self._sock
        if sock is not None:
            try:
                sock.shutdown(socket.SHUT_RDWR)
            except OSError:
                pass
        if self._thread.is_alive():
            self._thread.join(timeout=2.0)


class PtyEndpoint:
    """A pseudo-terminal pair standing in for a serial cable: the autopilot reads and writes the master side, a
    link opens `device` (the slave side) as it would /dev/ttyUSB0. Baud rates set on it are accepted and have no
    effect. `hang_up()` is the cable pulled: both sides closed, the link's reads fail."""

    def __init__(self, on_data: DataHandler, on_peer: PeerHandler, on_gone: PeerHandler) -> None:
        self._master, self._slave = os.openpty()
        tty.setraw(self._slave)  # no echo or line editing before the link sets its own mode
        os.set_blocking(self._master, False)  # nobody reading the other end must not stall the autopilot
        self.device = os.ttyname(self._slave)
        self.address = (self.device, 0)
        self._on_data = on_data
        self._on_gone = on_gone
        self._stop = threading.Event()
        self._closed = False
        self.dropped_writes = 0
        self._lock = threading.Lock()
        self._peer = Peer(f"pty:{self.device}", self._write)
        on_peer(self._peer)
        self._thread = threading.Thread(target=self._run, name="sim-pty", daemon=True)

    @property
    def kind(self) -> str:
        return "serial"

    def _write(self, data: bytes) -> None:
        with self._lock:
            if self._closed:
                return
            try:
                os.write(self._master, data)
            except BlockingIOError:
                self.dropped_writes += 1  # the line's buffer is full (nobody reads): bytes lost, as on a wire

    def start(self) -> None:
        self._thread.start()

    def _run(self) -> None:
        while not self._stop.is_set():
            try:
                ready, _, _ = select.select([self._master], [], [], _POLL_S)
                if not ready:
                    continue
                data = os.read(self._master, 65535)
            except OSError as exc:
                if self._stop.is_set() or exc.errno in (errno.EBADF, errno.EIO):
                    break
                log.debug("pty read: %s", exc)
                continue
            if not data:
                break
            self._peer.last_heard_wall_s = time.monotonic()
            self._on_data(self._peer, data)

    def hang_up(self) -> None:
        """Close both sides of the pseudo-terminal (idempotent)."""
        self._stop.set()
        if self._thread.is_alive() and self._thread is not threading.current_thread():
            self._thread.join(timeout=2.0)
        with self._lock:
            if self._closed:
                return
            self._closed = True
            self._peer.alive = False
            for fd in (self._master, self._slave):
                try:
                    os.close(fd)
                except OSError:
                    pass
        log.info("pty %s closed (cable pulled)", self.device)
        self._on_gone(self._peer)

    def stop(self) -> None:
        self.hang_up()
