"""The web operator page and its HTTP API (stdlib ThreadingHTTPServer): live MJPEG video, drag-to-select,
Follow / Stop / Abort, a status panel. Binds 127.0.0.1 by default; any other address needs a token, which every
control request must carry (`Authorization: Bearer TOKEN`); refused requests are logged.

Cross-site protection on loopback as well: control requests must be JSON POSTs (a foreign page cannot send those
without a CORS pre-flight, which is never granted), a foreign Origin is refused, and on a loopback bind the Host
header must name the loopback (DNS rebinding).
"""
from __future__ import annotations

import dataclasses
import hmac
import json
import logging
import math
import re
import socket
import threading
import time
from collections.abc import Callable
from http import HTTPStatus
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer
from importlib import resources
from typing import Any
from urllib.parse import parse_qs, urlsplit

from app.gcs.config import GcsError, WebConfig, read_secret_file
from app.gcs.mjpeg import BOUNDARY, STREAM_START, MjpegEncoder, multipart_chunk
from app.operator import OperatorControl, OperatorStatus

log = logging.getLogger(__name__)

STATIC_FILES = {"index.html": "text/html; charset=utf-8", "app.js": "text/javascript; charset=utf-8",
                "style.css": "text/css; charset=utf-8"}
MAX_BODY_BYTES = 4096
CONTROL_PATHS = ("/api/select", "/api/follow", "/api/stop", "/api/clear", "/api/abort")
LOOPBACK_HOSTS = ("127.0.0.1", "localhost", "[::1]", "::1")


def status_to_json(status: OperatorStatus, extra: dict[str, Any] | None = None) -> dict[str, Any]:
    """OperatorStatus as JSON-safe data (non-finite numbers become null)."""

    def clean(value: Any) -> Any:
        if isinstance(value, float):
            return value if math.isfinite(value) else None
        if isinstance(value, (list, tuple)):
            return [clean(v) for v in value]
        if isinstance(value, dict):
            return {str(k): clean(v) for k, v in value.items()}
        if isinstance(value, (str, int, bool)) or value is None:
            return value
        return str(value)

    data = clean(dataclasses.asdict(status))
    if extra:
        data["gcs"] = clean(extra)
    return data


class _Refusals:
    """Logs refused requests, at most one line per client and reason every 5 s (with a count)."""

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self._last: dict[tuple[str, str], tuple[float, int]] = {}
        self.count = 0

    def log(self, client: str, reason: str, path: str) -> None:
        now = time.monotonic()
        with self._lock:
            self.count += 1
            last, held = self._last.get((client, reason), (-math.inf, 0))
            if now - last >= 5.0:
                log.warning("web: refused %s from %s: %s%s", path, client, reason, f" (+{held} similar)" if held else "")
                self._last[(client, reason)] = (now, 0)
            else:
                self._last[(client, reason)] = (last, held + 1)


class WebServer:
    """Owns the HTTP server thread and the MJPEG encoder. `url` is where the page is once started."""

    def __init__(
        self,
        control: OperatorControl,
        config: WebConfig,
        encoder: MjpegEncoder,
        max_video_clients: int = 8,
        extra_status: Callable[[], dict[str, Any]] | None = None,
    ) -> None:
        self._control = control
        self._cfg = config
        self._encoder = encoder
        self._extra_status = extra_status
        self._video_slots = threading.BoundedSemaphore(max_video_clients)
        self.refusals = _Refusals()
        self._token: str | None = None
        if config.token_file is not None:
            self._token = read_secret_file(config.token_file, "web token").decode("utf-8", "replace")
            if len(self._token) < 8:
                raise GcsError(f"the web token in {config.token_file} is shorter than 8 characters")
        elif config.bind not in ("127.0.0.1", "localhost", "::1"):
            raise GcsError(f"web.bind={config.bind!r} listens beyond 127.0.0.1 and needs web.token_file")
        self._httpd: ThreadingHTTPServer | None = None
        self._thread: threading.Thread | None = None

    @property
    def token_required(self) -> bool:
        return self._token is not None

    def start(self) -> None:
        handler = _make_handler(self)
        family = socket.AF_INET6 if ":" in self._cfg.bind else socket.AF_INET

        class Server(ThreadingHTTPServer):
            address_family = family
            daemon_threads = True
            allow_reuse_address = True

        try:
            self._httpd = Server((self._cfg.bind, self._cfg.port), handler)
        except OSError as exc:
            raise GcsError(f"cannot listen on {self._cfg.bind}:{self._cfg.port}: {exc.strerror or exc}") from exc
        self._thread = threading.Thread(target=self._httpd.serve_forever, kwargs={"poll_interval": 0.2},
                                        name="gcs-web", daemon=True)
        self._thread.start()
        log.info("web operator page on %s (token %s, public video %s)", self.url,
                 "required" if self._token else "off", self._cfg.public_video)

    @property
    def port(self) -> int:
        assert self._httpd is not None, "not started"
        return int(self._httpd.server_address[1])

    @property
    def url(self) -> str:
        host = f"[{self._cfg.bind}]" if ":" in self._cfg.bind else self._cfg.bind
        return f"http://{host}:{self.port}/"

    def stop(self) -> None:
        if self._httpd is not None:
            self._httpd.shutdown()
            self._httpd.server_close()
        if self._thread is not None:
            self._thread.join(timeout=2.0)

    # --- checks (used by the handler) -------------------------------------------------------------------------
    def token_ok(self, presented: str | None) -> bool:
        if self._token is None:
            return True
        return presented is not None and hmac.compare_digest(presented.encode(), self._token.encode())

    def host_ok(self, host_header: str | None) -> bool:
        if self._cfg.bind not in ("127.0.0.1", "localhost", "::1") and self._token is not None:
            return True  # reachable by name on a network: the token is the guard
        if not host_header:
            return False
        host = host_header.rsplit(":", 1)[0] if not host_header.endswith("]") else host_header
        return host in LOOPBACK_HOSTS or host == self._cfg.bind

    def status_json(self) -> dict[str, Any]:
        extra = self._extra_status() if self._extra_status is not None else {}
        extra = dict(extra)
        extra["video_encode_ms"] = self._encoder.encode_ms
        return status_to_json(self._control.status(), extra)

    def control_action(self, path: str, body: dict[str, Any]) -> str:
        """Run one control request; returns a short message. Raises ValueError for bad input."""
        if path == "/api/select":
            box = body.get("box_norm")
            if not isinstance(box, (list, tuple)) or len(box) != 4:
                raise ValueError("box_norm must be [x, y, w, h] in 0..1")
            values = []
            for v in box:
                if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
                    raise ValueError("box_norm values must be finite numbers")
                values.append(float(v))
            x, y, w, h = values
            if not (0.0 <= x <= 1.0 and 0.0 <= y <= 1.0 and 0.0 < w <= 1.0 and 0.0 < h <= 1.0
                    and x + w <= 1.0 + 1e-6 and y + h <= 1.0 + 1e-6):
                raise ValueError("box_norm must lie inside the frame (x, y, w, h in 0..1, w and h > 0)")
            self._control.select_target((x, y, w, h))
            return "target selected"
        if path == "/api/follow":
            self._control.start_follow()
            return "following"
        if path == "/api/stop":
            self._control.stop_follow()
            return "follow stopped"
        if path == "/api/clear":
            self._control.clear_target()
            return "target cleared"
        if path == "/api/abort":
            self._control.abort()
            return "abort: safe stop"
        raise KeyError(path)


def _make_handler(server: WebServer) -> type[BaseHTTPRequestHandler]:
    class Handler(BaseHTTPRequestHandler):
        server_version = "followme-gcs"
        sys_version = ""
        timeout = 10  # a client that stops sending mid-request does not hold a thread for long
        protocol_version = "HTTP/1.1"

        def log_message(self, fmt: str, *args: object) -> None:  # route http.server's lines to logging
            text = re.sub(r"token=[^&\s\"]*", "token=<redacted>", fmt % args)  # never log the token
            log.debug("web %s: %s", self.client_address[0], text)

        # --- helpers ------------------------------------------------------------------------------------------
        def _client(self) -> str:
            return str(self.client_address[0])

        def _presented_token(self, allow_query: bool) -> str | None:
            auth = self.headers.get("Authorization", "")
            if auth.startswith("Bearer "):
                return auth[len("Bearer "):].strip()
            header = self.headers.get("X-Followme-Token")
            if header:
                return header.strip()
            if allow_query:
                values = parse_qs(urlsplit(self.path).query).get("token")
                if values:
                    return values[0]
            return None

        def _send(self, code: int, body: bytes, content_type: str, extra: dict[str, str] | None = None) -> None:
            self.send_response(code)
            self.send_header("Content-Type", content_type)
            self.send_header("Content-Length", str(len(body)))
            self.send_header("Cache-Control", "no-store")
            self.send_header("X-Content-Type-Options", "nosniff")
            self.send_header("X-Frame-Options", "DENY")
            for key, value in (extra or {}).items():
                self.send_header(key, value)
            self.end_headers()
            if self.command != "HEAD":
                self.wfile.write(body)

        def _json(self, code: int, data: dict[str, Any]) -> None:
            self._send(code, json.dumps(data).encode("utf-8"), "application/json")

        def _refuse(self, code: int, reason: str) -> None:
            server.refusals.log(self._client(), reason, urlsplit(self.path).path)
            self._json(code, {"ok": False, "error": reason})

        def _guard(self, needs_token: bool, allow_query_token: bool) -> bool:
            if not server.host_ok(self.headers.get("Host")):
                self._refuse(HTTPStatus.FORBIDDEN, "Host header is not this server (DNS rebinding?)")
                return False
            if needs_token and not server.token_ok(self._presented_token(allow_query_token)):
                self._refuse(HTTPStatus.UNAUTHORIZED, "missing or wrong token")
                return False
            return True

        # --- GET ----------------------------------------------------------------------------------------------
        def do_HEAD(self) -> None:
            self.do_GET()

        def do_GET(self) -> None:
            path = urlsplit(self.path).path
            view_needs_token = server.token_required and not server._cfg.public_video
            try:
                if path in ("/", "/index.html"):
                    if self._guard(False, False):
                        self._static("index.html")
                elif path.startswith("/static/"):
                    if self._guard(False, False):
                        self._static(path[len("/static/"):])
                elif path == "/api/info":
                    if self._guard(False, False):
                        self._json(HTTPStatus.OK, {"token_required": server.token_required,
                                                   "public_video": server._cfg.public_video,
                                                   "status_hz": server._cfg.status_hz})
                elif path == "/api/status":
                    if self._guard(server.token_required, False):
                        self._json(HTTPStatus.OK, server.status_json())
                elif path == "/snapshot.jpg":
                    if self._guard(view_needs_token, True):
                        _, jpeg = server._encoder.latest()
                        if jpeg is None:
                            self._json(HTTPStatus.SERVICE_UNAVAILABLE, {"ok": False, "error": "no video yet"})
                        else:
                            self._send(HTTPStatus.OK, jpeg, "image/jpeg")
                elif path == "/video.mjpg":
                    if self._guard(view_needs_token, True):
                        self._stream()
                else:
                    self._json(HTTPStatus.NOT_FOUND, {"ok": False, "error": "not found"})
            except OSError as exc:  # the client went away or stopped reading (send timeout)
                log.debug("web: %s to %s ended: %s", path, self._client(), exc)

        def _static(self, name: str) -> None:
            if name not in STATIC_FILES:
                self._json(HTTPStatus.NOT_FOUND, {"ok": False, "error": "not found"})
                return
            body = resources.files("app.gcs").joinpath("static", name).read_bytes()
            self._send(HTTPStatus.OK, body, STATIC_FILES[name],
                       {"Content-Security-Policy": "default-src 'self'; img-src 'self' blob: data:"})

        def _stream(self) -> None:
            if not server._video_slots.acquire(blocking=False):
                self._json(HTTPStatus.SERVICE_UNAVAILABLE, {"ok": False, "error": "too many video clients"})
                return
            try:
                self.send_response(HTTPStatus.OK)
                self.send_header("Content-Type", f"multipart/x-mixed-replace; boundary={BOUNDARY}")
                self.send_header("Cache-Control", "no-store")
                self.send_header("Connection", "close")
                self.end_headers()
                self.close_connection = True
                if self.command == "HEAD":
                    return
                self.wfile.write(STREAM_START)
                seq, jpeg = server._encoder.latest()
                while not server._encoder.stopped:
                    if jpeg is not None:
                        self.wfile.write(multipart_chunk(jpeg))
                        self.wfile.flush()
                    new_seq, new_jpeg = server._encoder.wait_next(seq, timeout_s=1.0)
                    if new_jpeg is not None:
                        seq, jpeg = new_seq, new_jpeg
                    # else: no new frame for 1 s (paused video): repeat the last one, which also notices a
                    # client that went away

            finally:
                server._video_slots.release()

        # --- POST ---------------------------------------------------------------------------------------------
        def do_POST(self) -> None:
            path = urlsplit(self.path).path
            try:
                length = int(self.headers.get("Content-Length", "0"))
            except ValueError:
                length = -1
            if not 0 <= length <= MAX_BODY_BYTES:
                self.close_connection = True
                self._refuse(HTTPStatus.REQUEST_ENTITY_TOO_LARGE, "bad or too large Content-Length")
                return
            try:
                raw = self.rfile.read(length) if length else b""
            except (TimeoutError, ConnectionResetError):
                return
            if path not in CONTROL_PATHS:
                self._json(HTTPStatus.NOT_FOUND, {"ok": False, "error": "not found"})
                return
            if not self._guard(server.token_required, False):
                return
            origin = self.headers.get("Origin")
            if origin and urlsplit(origin).netloc != self.headers.get("Host"):
                self._refuse(HTTPStatus.FORBIDDEN, f"cross-site request from {origin}")
                return
            if self.headers.get("Content-Type", "").split(";")[0].strip() != "application/json":
                self._refuse(HTTPStatus.UNSUPPORTED_MEDIA_TYPE, "control requests must be application/json")
                return
            try:
                body = json.loads(raw.decode("utf-8")) if raw else {}
                if not isinstance(body, dict):
                    raise ValueError("the body must be a JSON object")  # noqa: TRY004 - answered as 400
            except (ValueError, UnicodeDecodeError) as exc:
                self._json(HTTPStatus.BAD_REQUEST, {"ok": False, "error": f"bad JSON: {exc}"})
                return
            try:
                message = server.control_action(path, body)
            except ValueError as exc:
                self._json(HTTPStatus.BAD_REQUEST, {"ok": False, "error": str(exc)})
                return
            except Exception as exc:  # noqa: BLE001 - the pipeline refused: tell the operator why
                log.warning("web: %s refused by the pipeline: %s", path, exc)
                self._json(HTTPStatus.CONFLICT, {"ok": False, "error": str(exc) or type(exc).__name__})
                return
            log.info("web: %s from %s: %s", path, self._client(), message)
            self._json(HTTPStatus.OK, {"ok": True, "message": message, "status": server.status_json()})

    return Handler
