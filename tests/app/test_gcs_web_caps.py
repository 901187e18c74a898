"""What the web side may take from the control path: polled status built at most status_hz times a second for
all pollers, a fresh one after a control action, the video-client cap, and the web threads niced (Linux)."""
from __future__ import annotations

import os

import pytest

from app.gcs import start_ground_station
from app.priority import WEB_NICE
from tests.app.gcs_fakes import FakeControl
from tests.app.test_gcs_web import _cfg, _request


@pytest.fixture
def slow_status():
    control = FakeControl()
    gcs = start_ground_station(control, _cfg(status_hz=0.2))  # a 5 s cache: every poll here hits it
    yield control, gcs
    gcs.stop()


def test_polled_status_is_built_at_most_status_hz(slow_status) -> None:
    _, gcs = slow_status
    bodies = [_request(gcs, "GET", "/api/status") for _ in range(25)]
    assert all(code == 200 for code, _, _ in bodies)
    assert gcs.web.status_builds == 1
    assert all(data == bodies[0][1] for _, data, _ in bodies)


def test_a_control_action_refreshes_the_polled_status(slow_status) -> None:
    _, gcs = slow_status
    assert _request(gcs, "GET", "/api/status")[1]["state"] == "AWAITING_TARGET"
    code, _, _ = _request(gcs, "POST", "/api/select", {"box_norm": [0.1, 0.2, 0.3, 0.4]})
    assert code == 200
    assert _request(gcs, "GET", "/api/status")[1]["state"] == "TRACKING"


def test_video_clients_are_capped() -> None:
    from app.gcs import GcsConfig

    control = FakeControl()
    cfg = GcsConfig.from_dict({"mavlink": {"enabled": False}, "web": {"port": 0},
                               "video": {"max_video_clients": 1}, "process": False})
    gcs = start_ground_station(control, cfg)
    try:
        gcs.web.video_clients = 1  # one viewer streaming
        assert _request(gcs, "GET", "/video.mjpg")[0] == 503
    finally:
        gcs.web.video_clients = 0
        gcs.stop()


@pytest.mark.skipif(not hasattr(os, "getpriority"), reason="per-thread nice is Linux")
def test_web_threads_run_nicer_than_the_caller(slow_status) -> None:
    _, gcs = slow_status
    mine = os.getpriority(os.PRIO_PROCESS, 0)
    for thread in (gcs.web._thread, gcs.encoder._thread):
        assert os.getpriority(os.PRIO_PROCESS, thread.native_id) >= min(19, mine + WEB_NICE)


def test_accepted_connections_get_tcp_nodelay() -> None:
    """asyncio sets TCP_NODELAY on an accepted connection only when its socket says IPPROTO_TCP (it copies the
    listening socket's proto); without it a keep-alive answer (an Abort) waited 40 ms for Nagle + delayed ACK."""
    import asyncio.base_events
    import socket

    from app.gcs.config import WebConfig
    from app.gcs.mjpeg import MjpegEncoder
    from app.gcs.web import WebServer

    control = FakeControl()
    server = WebServer(control, WebConfig(port=0), MjpegEncoder(control.latest_annotated_frame), 1, dict)
    listening = server._listen()
    client = socket.create_connection(("127.0.0.1", server.port))
    try:
        listening.setblocking(True)
        accepted, _ = listening.accept()
        try:
            assert accepted.proto == socket.IPPROTO_TCP
            asyncio.base_events._set_nodelay(accepted)  # what the event loop's transport does with it
            assert accepted.getsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY) == 1
        finally:
            accepted.close()
    finally:
        client.close()
        listening.close()
