"""The web server's pushes and lifecycle with a fake pipeline: the status WebSocket (pushed on change, guarded
like the API), one JPEG encode per frame for any number of MJPEG viewers, the body limit without a
Content-Length, default deny for unknown paths, and a stop that leaves no thread or socket behind."""
from __future__ import annotations

import base64
import hashlib
import http.client
import json
import logging
import os
import socket
import threading
import time

import numpy as np
import pytest
from websockets.sync.client import connect

import tests.app.test_gcs_web as api_tests
from app.gcs import start_ground_station
from tests.app.gcs_fakes import FakeControl

# the HTTP API tests' stations, as fixtures here too: loopback without a token, and 127.0.0.2 with TOKEN
TOKEN, _cfg, local, remote = api_tests.TOKEN, api_tests._cfg, api_tests.local, api_tests.remote


def _socket(gcs, query: str = "", origin: str | None = None):
    bind, port = gcs.web._cfg.bind, gcs.web.port
    sock = socket.create_connection((bind, port), timeout=5)  # our own socket: no proxy lookup
    return connect(f"ws://{bind}:{port}/ws/status{query}", sock=sock, origin=origin, open_timeout=5)


def _handshake(gcs, query: str = "", host: str | None = None, origin: str | None = None) -> int:
    conn = http.client.HTTPConnection(gcs.web._cfg.bind, gcs.web.port, timeout=5)
    headers = {"Upgrade": "websocket", "Connection": "Upgrade", "Sec-WebSocket-Version": "13",
               "Sec-WebSocket-Key": base64.b64encode(os.urandom(16)).decode()}
    if host is not None:
        headers["Host"] = host
    if origin is not None:
        headers["Origin"] = origin
    conn.request("GET", "/ws/status" + query, headers=headers)
    status = conn.getresponse().status
    conn.close()
    return status


def _post(gcs, path: str, body: object) -> int:
    conn = http.client.HTTPConnection(gcs.web._cfg.bind, gcs.web.port, timeout=5)
    conn.request("POST", path, body=json.dumps(body), headers={"Content-Type": "application/json"})
    status = conn.getresponse().status
    conn.close()
    return status


def _next_state(ws, want: str, timeout_s: float = 5.0) -> dict:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        message = json.loads(ws.recv(timeout=max(0.01, deadline - time.monotonic())))
        assert message["type"] == "status" and isinstance(message["seq"], int)
        if message["status"]["state"] == want:
            return message
    raise AssertionError(f"no status {want} within {timeout_s} s")


def test_status_socket_pushes_each_change(local) -> None:
    control, gcs = local
    with _socket(gcs) as ws:
        first = _next_state(ws, "AWAITING_TARGET")
        assert first["status"]["battery_remaining_frac"] == 0.8 and "gcs" in first["status"]
        control.select_target((0.1, 0.2, 0.3, 0.4))  # a change made elsewhere (QGroundControl, the pipeline)
        assert _next_state(ws, "TRACKING")["status"]["box_norm"] == [0.1, 0.2, 0.3, 0.4]
        assert _post(gcs, "/api/abort", {}) == 200  # a change made through the API
        _next_state(ws, "HOLDING")
        assert gcs.web.status_clients == 1
    deadline = time.monotonic() + 3
    while gcs.web.status_clients and time.monotonic() < deadline:
        time.sleep(0.02)
    assert gcs.web.status_clients == 0, "a closed socket is forgotten"


def test_status_socket_is_guarded_like_the_api(local, remote, caplog) -> None:
    _, gcs = local
    assert _handshake(gcs) == 101
    assert _handshake(gcs, origin="http://evil.example") == 403  # cross-site WebSocket hijacking
    assert _handshake(gcs, host="evil.example:80") == 403  # DNS rebinding
    control, gcs_remote = remote
    assert _handshake(gcs_remote) == 401
    assert _handshake(gcs_remote, query="?token=wrong-token-123") == 401
    with caplog.at_level(logging.DEBUG, logger="uvicorn.error"), \
            _socket(gcs_remote, query=f"?token={TOKEN}") as ws:
        _next_state(ws, "AWAITING_TARGET")
    assert any("token=<redacted>" in r.getMessage() for r in caplog.records)
    assert not any(TOKEN in r.getMessage() for r in caplog.records), "the token must never reach the log"
    assert gcs.web.refusals.count == 2 and gcs_remote.web.refusals.count == 2
    assert control.calls == []


def _read_parts(resp: http.client.HTTPResponse, into: list[bytes], stop: threading.Event) -> None:
    try:
        assert resp.read(len(b"--frame\r\n")) == b"--frame\r\n"
        while not stop.is_set():
            head = b""
            while not head.endswith(b"\r\n\r\n"):
                byte = resp.read(1)
                if not byte:
                    return
                head += byte
            length = int(head.split(b"Content-Length: ")[1].split(b"\r\n")[0])
            into.append(resp.read(length))
            assert resp.read(len(b"\r\n--frame\r\n")) == b"\r\n--frame\r\n"
    except (OSError, ValueError, AssertionError, http.client.HTTPException):
        return  # the test ended the stream


def test_four_viewers_share_one_encode_per_frame(local) -> None:
    control, gcs = local
    viewers, stop = [], threading.Event()
    for _ in range(4):
        conn = http.client.HTTPConnection("127.0.0.1", gcs.web.port, timeout=5)
        conn.request("GET", "/video.mjpg")
        sock = conn.sock  # the response owns the connection from here; shutdown() ends a blocked read
        resp = conn.getresponse()
        assert resp.status == 200
        parts: list[bytes] = []
        thread = threading.Thread(target=_read_parts, args=(resp, parts, stop), daemon=True)
        thread.start()
        viewers.append((sock, parts, thread))
    try:
        deadline = time.monotonic() + 5
        while gcs.web.video_clients < 4 and time.monotonic() < deadline:
            time.sleep(0.01)
        assert gcs.web.video_clients == 4
        encodes_before = gcs.encoder.encodes
        frames = 6
        for i in range(frames):
            before = gcs.encoder.encodes
            control.frame = np.full((180, 320, 3), 20 + 35 * i, np.uint8)
            deadline = time.monotonic() + 5
            while gcs.encoder.encodes == before and time.monotonic() < deadline:
                time.sleep(0.005)
            _, jpeg = gcs.encoder.latest()
            while not all(parts and parts[-1] == jpeg for _, parts, _ in viewers) and time.monotonic() < deadline:
                time.sleep(0.005)  # every viewer has the frame before the next one comes
        encodes = gcs.encoder.encodes - encodes_before
        for _, parts, _ in viewers:
            distinct = {hashlib.sha1(p).hexdigest() for p in parts}
            assert len(distinct) >= frames, "each viewer got each frame"
        per_frame = encodes / frames
        print(f"\nMJPEG with 4 viewers: {encodes} encodes for {frames} frames = {per_frame:.2f} per frame")
        assert per_frame == 1.0
    finally:
        stop.set()
        for sock, _, thread in viewers:
            sock.shutdown(socket.SHUT_RDWR)
            thread.join(timeout=3)
            sock.close()
    deadline = time.monotonic() + 3
    while gcs.web.video_clients and time.monotonic() < deadline:
        time.sleep(0.02)
    assert gcs.web.video_clients == 0, "the viewer slots are given back"


def test_a_body_without_length_is_still_limited(local) -> None:
    control, gcs = local
    conn = http.client.HTTPConnection("127.0.0.1", gcs.web.port, timeout=5)
    conn.putrequest("POST", "/api/select")
    conn.putheader("Content-Type", "application/json")
    conn.putheader("Transfer-Encoding", "chunked")
    conn.endheaders()
    chunk = b"x" * 3000
    try:
        for _ in range(3):
            conn.send(f"{len(chunk):x}\r\n".encode() + chunk + b"\r\n")
        conn.send(b"0\r\n\r\n")
    except OSError:
        pass  # the server may close as soon as it has seen too much
    assert conn.getresponse().status == 413
    conn.close()
    assert control.calls == []


def test_a_stalled_body_times_out(local, monkeypatch) -> None:
    import app.gcs.web_guard as guard

    monkeypatch.setattr(guard, "BODY_TIMEOUT_S", 0.3)
    control, gcs = local
    with socket.create_connection(("127.0.0.1", gcs.web.port), timeout=5) as sock:
        sock.sendall(b"POST /api/abort HTTP/1.1\r\nHost: 127.0.0.1\r\nContent-Type: application/json\r\n"
                     b"Content-Length: 100\r\n\r\n{")
        assert sock.recv(1024).startswith(b"HTTP/1.1 408")
    assert control.calls == []


def test_a_silent_connection_is_closed(monkeypatch) -> None:
    import app.gcs.web_guard as guard

    monkeypatch.setattr(guard, "HEAD_TIMEOUT_S", 0.3)
    with start_ground_station(FakeControl(), _cfg()) as gcs, \
            socket.create_connection(("127.0.0.1", gcs.web.port), timeout=5) as sock:
        started = time.monotonic()
        sock.sendall(b"GET / HTTP/1.1\r\n")  # and never the rest of the head
        assert sock.recv(1024) == b"", "closed without an answer"
        assert time.monotonic() - started < 3.0


def test_unknown_paths_need_the_token_beyond_loopback(local, remote) -> None:
    _, gcs = local
    conn = http.client.HTTPConnection("127.0.0.1", gcs.web.port, timeout=5)
    conn.request("GET", "/nothing-here")
    assert conn.getresponse().status == 404
    conn.close()
    _, gcs_remote = remote
    conn = http.client.HTTPConnection("127.0.0.2", gcs_remote.web.port, timeout=5)
    conn.request("GET", "/nothing-here")
    assert conn.getresponse().status == 401  # default deny: a route added later is not open by accident
    conn.close()


def test_stop_ends_streams_and_sockets_and_leaves_nothing_running() -> None:
    before = set(threading.enumerate())
    control = FakeControl()
    gcs = start_ground_station(control, _cfg())
    port = gcs.web.port
    conn = http.client.HTTPConnection("127.0.0.1", port, timeout=5)
    conn.request("GET", "/video.mjpg")
    resp = conn.getresponse()
    assert resp.read(len(b"--frame\r\n")) == b"--frame\r\n"
    ws = _socket(gcs)
    ws.recv(timeout=5)
    started = time.monotonic()
    gcs.stop()
    took_s = time.monotonic() - started
    assert took_s < 3.0, f"stop took {took_s:.1f} s"
    with pytest.raises(Exception):  # noqa: B017 - closed (1001 or 1012), either way the socket is over
        while True:
            ws.recv(timeout=3)
    ws.close()
    data = b""
    try:
        while chunk := resp.read1(65536):
            data += chunk
    except (OSError, http.client.HTTPException):
        pass
    conn.close()
    with pytest.raises(ConnectionRefusedError):
        socket.create_connection(("127.0.0.1", port), timeout=2).close()
    deadline = time.monotonic() + 3
    while (left := [t for t in threading.enumerate() if t.is_alive() and t not in before]) and \
            time.monotonic() < deadline:
        time.sleep(0.05)
    assert not left, left
