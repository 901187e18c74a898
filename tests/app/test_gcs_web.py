"""The web operator page's HTTP API with a fake pipeline: control requests, the token rule, cross-site guards,
MJPEG streaming, and the one-call start_ground_station wiring."""
from __future__ import annotations

import http.client
import json
import time

import pytest

from app.gcs import GcsConfig, GcsError, start_ground_station
from tests.app.gcs_fakes import FakeControl

TOKEN = "correct-horse-battery"


def _cfg(**web: object) -> GcsConfig:
    """In-process (`process: false`): these tests look at the parts themselves (app/gcs/process.py's tests run
    the same API through the ground-station process)."""
    return GcsConfig.from_dict({"mavlink": {"enabled": False}, "web": {"port": 0, **web}, "process": False})


def _request(gcs, method: str, path: str, body: object = None, headers: dict | None = None,
             host: str | None = None) -> tuple[int, dict | bytes, dict]:
    bind = gcs.web._cfg.bind
    conn = http.client.HTTPConnection(bind, gcs.web.port, timeout=5)
    hdrs = dict(headers or {})
    if body is not None:
        hdrs.setdefault("Content-Type", "application/json")
    if host is not None:
        hdrs["Host"] = host
    conn.request(method, path, body=json.dumps(body) if body is not None else None, headers=hdrs)
    resp = conn.getresponse()
    data = resp.read()
    conn.close()
    if resp.getheader("Content-Type", "").startswith("application/json"):
        return resp.status, json.loads(data), dict(resp.getheaders())
    return resp.status, data, dict(resp.getheaders())


@pytest.fixture
def local():
    control = FakeControl()
    gcs = start_ground_station(control, _cfg())
    yield control, gcs
    gcs.stop()


def test_page_and_static_files_are_served(local) -> None:
    _, gcs = local
    code, body, headers = _request(gcs, "GET", "/")
    assert code == 200 and b"btn-abort" in body and "Content-Security-Policy" in headers
    assert _request(gcs, "GET", "/static/app.js")[0] == 200
    assert _request(gcs, "GET", "/static/../config.py")[0] == 404


def test_select_follow_abort_over_the_api(local) -> None:
    control, gcs = local
    code, data, _ = _request(gcs, "POST", "/api/select", {"box_norm": [0.1, 0.2, 0.3, 0.4]})
    assert code == 200 and data["ok"] and data["status"]["state"] == "TRACKING"
    assert control.calls[-1] == ("select_target", (0.1, 0.2, 0.3, 0.4))
    code, data, _ = _request(gcs, "POST", "/api/follow", {})
    assert code == 200 and data["status"]["state"] == "FOLLOWING"
    code, data, _ = _request(gcs, "GET", "/api/status")
    assert code == 200 and data["state"] == "FOLLOWING" and data["flight_mode"] == "OFFBOARD"
    assert data["battery_remaining_frac"] == 0.8 and "gcs" in data
    code, data, _ = _request(gcs, "POST", "/api/abort", {})
    assert code == 200 and data["status"]["state"] == "HOLDING" and "safe stop" in data["message"]


@pytest.mark.parametrize(
    "box", [[0.5, 0.5, 0.6, 0.1], [0.1, 0.1, 0.0, 0.2], ["a", 0, 0, 0], [0.1, 0.1, 0.2], [1e999, 0, 0.1, 0.1], None]
)
def test_bad_boxes_are_400_and_never_applied(local, box) -> None:
    control, gcs = local
    code, data, _ = _request(gcs, "POST", "/api/select", {"box_norm": box})
    assert code == 400 and not data["ok"]
    assert control.calls == []


def test_pipeline_refusal_is_409_with_the_reason(local) -> None:
    _, gcs = local
    code, data, _ = _request(gcs, "POST", "/api/follow", {})
    assert code == 409 and "cannot follow" in data["error"]


def test_cross_site_requests_are_refused_on_loopback(local) -> None:
    control, gcs = local
    code, _, _ = _request(gcs, "POST", "/api/abort", {}, headers={"Origin": "http://evil.example"})
    assert code == 403
    code, _, _ = _request(gcs, "POST", "/api/abort", None, headers={"Content-Type": "text/plain"})
    assert code == 415
    code, _, _ = _request(gcs, "GET", "/api/status", host="evil.example:80")  # DNS rebinding
    assert code == 403
    assert control.calls == []
    assert gcs.web.refusals.count == 3


def test_oversized_body_is_refused(local) -> None:
    control, gcs = local
    code, _, _ = _request(gcs, "POST", "/api/select", {"box_norm": [0.1] * 4, "pad": "x" * 10000})
    assert code == 413 and control.calls == []


def test_mjpeg_stream_sends_jpeg_parts(local) -> None:
    control, gcs = local
    conn = http.client.HTTPConnection("127.0.0.1", gcs.web.port, timeout=5)
    conn.request("GET", "/video.mjpg")
    resp = conn.getresponse()
    assert resp.status == 200
    assert resp.getheader("Content-Type") == "multipart/x-mixed-replace; boundary=frame"
    got = b""
    deadline = time.monotonic() + 5
    while got.count(b"\xff\xd9") < 2 and time.monotonic() < deadline:
        control.new_frame()
        got += resp.read1(65536)
    conn.close()
    assert got.startswith(b"--frame\r\nContent-Type: image/jpeg")
    assert b"\xff\xd9\r\n--frame\r\nContent-Type" in got  # each part ends with the next boundary
    assert got.count(b"\xff\xd8") >= 2, "two JPEG frames"
    code, body, _ = _request(gcs, "GET", "/snapshot.jpg")
    assert code == 200 and body[:2] == b"\xff\xd8"
    code, body, headers = _request(gcs, "HEAD", "/video.mjpg")  # answers at once, no endless body
    assert code == 200 and body == b"" and headers["Content-Type"].startswith("multipart/x-mixed-replace")


def test_beyond_loopback_without_token_refuses_to_start(tmp_path) -> None:
    from app.gcs.config import WebConfig
    from app.gcs.mjpeg import MjpegEncoder
    from app.gcs.web import WebServer

    # the config check and, independently, the server itself refuse
    with pytest.raises(Exception, match="token_file"):
        _cfg(bind="127.0.0.2")
    unchecked = WebConfig.model_construct(bind="127.0.0.2", port=0, token_file=None, public_video=False,
                                          status_hz=5.0, enabled=True)
    with pytest.raises(GcsError, match="token_file"):
        WebServer(FakeControl(), unchecked, MjpegEncoder(lambda: None))


@pytest.fixture
def remote(tmp_path):
    token_file = tmp_path / "web.token"
    token_file.write_text(TOKEN + "\n")
    control = FakeControl()
    gcs = start_ground_station(control, _cfg(bind="127.0.0.2", token_file=str(token_file)))
    yield control, gcs
    gcs.stop()


def test_beyond_loopback_every_control_request_needs_the_token(remote, caplog) -> None:
    control, gcs = remote
    for path in ("/api/select", "/api/follow", "/api/stop", "/api/clear", "/api/abort"):
        code, data, _ = _request(gcs, "POST", path, {"box_norm": [0.1, 0.1, 0.2, 0.2]})
        assert code == 401 and not data["ok"], path
        code, _, _ = _request(gcs, "POST", path, {"box_norm": [0.1, 0.1, 0.2, 0.2]},
                              headers={"Authorization": "Bearer wrong-token"})
        assert code == 401, path
    assert control.calls == []
    assert any("refused" in r.getMessage() and "token" in r.getMessage() for r in caplog.records)
    assert _request(gcs, "GET", "/api/status")[0] == 401
    assert _request(gcs, "GET", "/video.mjpg")[0] == 401
    code, data, _ = _request(gcs, "POST", "/api/select", {"box_norm": [0.1, 0.1, 0.2, 0.2]},
                             headers={"Authorization": f"Bearer {TOKEN}"})
    assert code == 200 and control.status().state == "TRACKING"
    assert _request(gcs, "GET", "/api/info")[1]["token_required"] is True
    import logging

    with caplog.at_level(logging.DEBUG, logger="app.gcs.web"):
        assert _request(gcs, "GET", f"/snapshot.jpg?token={TOKEN}")[0] in (200, 503)
    assert not any(TOKEN in r.getMessage() for r in caplog.records), "the token must never reach the log"
    assert any("token=<redacted>" in r.getMessage() for r in caplog.records)


def test_public_video_opens_the_video_only(tmp_path) -> None:
    token_file = tmp_path / "web.token"
    token_file.write_text(TOKEN)
    control = FakeControl()
    gcs = start_ground_station(control, _cfg(bind="127.0.0.2", token_file=str(token_file), public_video=True))
    try:
        deadline = time.monotonic() + 5
        while gcs.encoder.latest()[1] is None and time.monotonic() < deadline:
            time.sleep(0.02)
        assert _request(gcs, "GET", "/snapshot.jpg")[0] == 200
        assert _request(gcs, "GET", "/api/status")[0] == 401
        assert _request(gcs, "POST", "/api/abort", {})[0] == 401
        assert control.calls == []
    finally:
        gcs.stop()


def test_start_ground_station_wires_mavlink_and_web(tmp_path) -> None:
    control = FakeControl()
    cfg = GcsConfig.from_dict({"mavlink": {"gcs_url": "udpin:127.0.0.1:0"}, "web": {"port": 0},
                               "video": {"rtp": {"enabled": True}}, "process": False})
    gcs = start_ground_station(control, cfg)
    try:
        assert gcs.web_url.startswith("http://127.0.0.1:")
        assert gcs.mavlink_address[1] > 0
        from app.gcs.rtp import gstreamer_support

        if not gstreamer_support().available:
            assert gcs.rtp is None and "GStreamer" in gcs.rtp_error
            assert _request(gcs, "GET", "/api/status")[1]["gcs"]["rtp"] == gcs.rtp_error
    finally:
        gcs.stop()
    gcs.stop()  # idempotent


def test_on_vehicle_link_without_a_connection_is_a_clear_error() -> None:
    from app.gcs import GcsConfigError

    with pytest.raises(GcsConfigError, match=r"on_vehicle_link .*Set gcs.process: false"):
        GcsConfig.from_dict({"mavlink": {"gcs_url": None, "on_vehicle_link": True}, "web": {"enabled": False}})
    cfg = GcsConfig.from_dict({"mavlink": {"gcs_url": None, "on_vehicle_link": True}, "web": {"enabled": False},
                               "process": False})
    with pytest.raises(GcsConfigError, match="on_vehicle_link"):
        start_ground_station(FakeControl(), cfg)


def test_sign_vehicle_link_signs_the_applications_connection(tmp_path) -> None:
    from pymavlink.dialects.v20 import common as mav2

    key_file = tmp_path / "vehicle.key"
    key_file.write_bytes(bytes(range(32)))

    class FakeMavutil:
        def __init__(self) -> None:
            self.written: list[bytes] = []
            self.message_hooks: list = []
            self.mav = mav2.MAVLink(self, srcSystem=245, srcComponent=191)

        def write(self, data: bytes) -> None:
            self.written.append(bytes(data))

    conn = FakeMavutil()
    cfg = GcsConfig.from_dict({"mavlink": {"gcs_url": None, "signing": {"key_file": str(key_file),
                                                                        "sign_vehicle_link": True}},
                               "web": {"enabled": False}, "process": False})
    gcs = start_ground_station(FakeControl(), cfg, vehicle_mavlink=conn)
    try:
        conn.mav.heartbeat_send(6, 8, 0, 0, 4)  # what the application's link sends is now signed
        checker = mav2.MAVLink(None)
        checker.signing.secret_key = bytes(range(32))
        decoded = checker.parse_buffer(conn.written[-1])
        assert decoded and decoded[0].get_signed()
    finally:
        gcs.stop()
    with pytest.raises(Exception, match="sign_vehicle_link"):
        GcsConfig.from_dict({"mavlink": {"signing": {"sign_vehicle_link": True}}})
    with pytest.raises(Exception, match="sign_vehicle_link"):
        start_ground_station(FakeControl(), cfg)


@pytest.mark.parametrize("process", [False, True])
def test_a_port_in_use_is_a_clear_error_and_nothing_is_left_running(process: bool) -> None:
    import multiprocessing
    import socket
    import threading

    busy = socket.socket()
    busy.bind(("127.0.0.1", 0))
    busy.listen(1)
    port = busy.getsockname()[1]
    before = {t.name for t in threading.enumerate()}
    cfg = GcsConfig.from_dict({"mavlink": {"gcs_url": "udpin:127.0.0.1:0"}, "web": {"port": port},
                               "process": process})
    try:
        with pytest.raises(GcsError, match=f"cannot listen on 127.0.0.1:{port}"):
            start_ground_station(FakeControl(), cfg)
    finally:
        busy.close()
    time.sleep(0.3)
    leftover = {t.name for t in threading.enumerate() if t.is_alive()} - before
    assert not {n for n in leftover if n.startswith("gcs-")}, leftover
    assert not [p for p in multiprocessing.active_children() if p.name == "followme-gcs"]
