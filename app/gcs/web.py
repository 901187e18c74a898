"""The web operator page and its HTTP API (starlette on uvicorn, in its own thread and event loop): live MJPEG
video, drag-to-select, Follow / Stop / Abort, and a status panel that the server pushes over a WebSocket.

Binds 127.0.0.1 by default; any other address needs a token, which every control and status request must carry
(`Authorization: Bearer TOKEN`). The security rules (token, Host, Origin, JSON-only control, body limit) are one
middleware, web_guard.py, that runs before any route. The routes only call the pipeline's operator protocol
(quick, non-blocking calls), so the web side never holds up the control path.
"""
from __future__ import annotations

import asyncio
import dataclasses
import json
import logging
import math
import re
import socket
import threading
import time
from collections.abc import Callable
from importlib import resources
from typing import Any

import uvicorn
from starlette.applications import Starlette
from starlette.middleware import Middleware
from starlette.requests import Request
from starlette.responses import JSONResponse, Response
from starlette.routing import Route, WebSocketRoute

from app.gcs.config import GcsError, WebConfig, read_secret_file
from app.gcs.mjpeg import MjpegEncoder, multipart_chunk
from app.gcs.web_guard import (
    LOOPBACK_BINDS,
    Access,
    AccessRules,
    HeadDeadlineProtocol,
    Refusals,
    WebGuard,
    redact_server_logs,
)
from app.gcs.web_push import (
    IDLE_REPEAT_S,
    Latest,
    MjpegStream,
    mjpeg_headers,
    serve_status_socket,
    status_message,
)
from app.operator import OperatorControl, OperatorStatus
from app.priority import WEB_NICE, lower_thread_priority

log = logging.getLogger(__name__)

STATIC_FILES = {"index.html": "text/html; charset=utf-8", "app.js": "text/javascript; charset=utf-8",
                "style.css": "text/css; charset=utf-8", "favicon.svg": "image/svg+xml"}
PAGE_CSP = "default-src 'self'; img-src 'self' blob: data:; connect-src 'self'"
CONTROL_PATHS = ("/api/select", "/api/follow", "/api/stop", "/api/clear", "/api/abort", "/api/mode",
                 "/api/reacquire")
STATUS_SOCKET_PATH = "/ws/status"
START_TIMEOUT_S = 10.0
STOP_TIMEOUT_S = 5.0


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


_CODE_PREFIX = re.compile(r"^(?:[a-z]+_[a-z_]+|reacquire): ")  # "start_follow: ", "select_target: ", ...


def plain_error(text: str) -> str:
    """A refusal as the operator reads it: without the name of the call that refused ("start_follow: ...";
    what follows it then starts with a capital)."""
    text = text.strip()
    plain = _CODE_PREFIX.sub("", text, count=1)
    return plain if plain == text else plain[:1].upper() + plain[1:]


def access_of(path: str) -> Access:
    """Which rule a path falls under; anything not listed needs the token (default deny)."""
    if path in ("/", "/index.html", "/api/info", "/favicon.ico") or path.startswith("/static/"):
        return Access.PUBLIC
    if path in ("/video.mjpg", "/snapshot.jpg"):
        return Access.VIEW
    return Access.CONTROL


def _error(code: int, text: str) -> JSONResponse:
    return JSONResponse({"ok": False, "error": text}, status_code=code)


class _AsgiEndpoint:
    """Wraps a coroutine taking (scope, receive, send): starlette mounts an object that is not a function as a
    raw ASGI app (the status socket speaks plain ASGI messages, web_push.py)."""

    def __init__(self, handler: Callable[..., Any]) -> None:
        self._handler = handler

    async def __call__(self, scope: Any, receive: Any, send: Any) -> None:
        await self._handler(scope, receive, send)


class WebServer:
    """Owns the web server's thread and event loop. `url` is where the page is once started."""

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
        self._max_video_clients = max_video_clients
        self.refusals = Refusals()
        token: str | None = None
        if config.token_file is not None:
            token = read_secret_file(config.token_file, "web token").decode("utf-8", "replace")
            if len(token) < 8:
                raise GcsError(f"the web token in {config.token_file} is shorter than 8 characters")
        elif config.bind not in LOOPBACK_BINDS:
            raise GcsError(f"web.bind={config.bind!r} listens beyond 127.0.0.1 and needs web.token_file")
        self._rules = AccessRules(bind=config.bind, token=token, public_video=config.public_video)
        self._static = {name: resources.files("app.gcs").joinpath("static", name).read_bytes()
                        for name in STATIC_FILES}
        self.video_clients = 0  # these two change on the event loop only
        self.status_clients = 0
        self._status_cache: tuple[float, bytes] | None = None  # (built at, body) of GET /api/status
        self.status_builds = 0
        self._loop: asyncio.AbstractEventLoop | None = None
        self._frames: Latest | None = None  # multipart parts, one per encoded frame
        self._statuses: Latest | None = None  # status messages, one per pushed status
        self._dirty: asyncio.Event | None = None
        self._dirty_pending = False
        self._server: uvicorn.Server | None = None
        self._sock: socket.socket | None = None
        self._port: int | None = None
        self._thread: threading.Thread | None = None
        self._ready = threading.Event()
        self._listening = False

    @property
    def token_required(self) -> bool:
        return self._rules.token_required

    # --- lifecycle --------------------------------------------------------------------------------------------
    def start(self) -> None:
        """Listen, then serve from the `gcs-web` thread; raises GcsError (nothing left running) on failure."""
        self._sock = self._listen()
        redact_server_logs()
        try:
            config = uvicorn.Config(
                self._build_app(), log_config=None, log_level="warning", access_log=False, lifespan="off",
                http=HeadDeadlineProtocol, ws="websockets-sansio", ws_max_size=4096, ws_per_message_deflate=False,
                proxy_headers=False, server_header=False, timeout_keep_alive=5, timeout_graceful_shutdown=2,
                limit_concurrency=128, h11_max_incomplete_event_size=16 * 1024,
            )
            config.load()
        except Exception as exc:
            self._sock.close()
            raise GcsError(f"the web server cannot be set up: {exc}") from exc
        self._server = uvicorn.Server(config)
        self._thread = threading.Thread(target=self._run, name="gcs-web", daemon=True)
        self._thread.start()
        if not self._ready.wait(START_TIMEOUT_S) or not self._listening:
            self.stop()
            raise GcsError(f"the web server on {self._cfg.bind}:{self._cfg.port} did not start")
        self._control.add_status_listener(self._on_status)
        log.info("web operator page on %s (token %s, public video %s)", self.url,
                 "required" if self.token_required else "off", self._cfg.public_video)

    def _listen(self) -> socket.socket:
        family = socket.AF_INET6 if ":" in self._cfg.bind else socket.AF_INET
        # proto named: asyncio sets TCP_NODELAY on accepted connections only when their proto says TCP (the
        # accepted socket copies ours). Without it, a keep-alive answer waits 40 ms for Nagle + delayed ACK.
        sock = socket.socket(family, socket.SOCK_STREAM, socket.IPPROTO_TCP)
        try:
            sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
            sock.bind((self._cfg.bind, self._cfg.port))
            sock.listen(128)
        except OSError as exc:
            sock.close()
            raise GcsError(f"cannot listen on {self._cfg.bind}:{self._cfg.port}: {exc.strerror or exc}") from exc
        sock.setblocking(False)
        self._port = int(sock.getsockname()[1])
        return sock

    def _run(self) -> None:
        lower_thread_priority(WEB_NICE)  # operator traffic waits for the control path, never the reverse
        try:
            asyncio.run(self._serve())
        except BaseException:  # uvicorn exits the process on a failed start: keep that inside this thread
            log.exception("web server stopped with an error")
        finally:
            self._ready.set()
            if self._sock is not None:
                self._sock.close()

    async def _serve(self) -> None:
        assert self._server is not None and self._sock is not None
        self._frames, self._statuses, self._dirty = Latest(), Latest(), asyncio.Event()
        self._loop = asyncio.get_running_loop()
        self._encoder.add_listener(self._on_jpeg)
        _, jpeg = self._encoder.latest()
        if jpeg is not None:  # a frame encoded before we listened (the encoder normally starts after us)
            self._frames.publish(multipart_chunk(jpeg))
        pump = asyncio.ensure_future(self._pump_status())
        serving = asyncio.ensure_future(self._server.serve(sockets=[self._sock]))
        while not self._server.started and not serving.done():
            await asyncio.sleep(0.01)
        self._listening = self._server.started
        self._ready.set()
        try:
            await serving
        finally:
            pump.cancel()
            self._encoder.remove_listener(self._on_jpeg)

    @property
    def port(self) -> int:
        assert self._port is not None, "not started"
        return self._port

    @property
    def url(self) -> str:
        host = f"[{self._cfg.bind}]" if ":" in self._cfg.bind else self._cfg.bind
        return f"http://{host}:{self.port}/"

    def stop(self) -> None:
        """End the streams and status sockets, then the server; joins its thread (idempotent)."""
        loop = self._loop
        if loop is not None:
            try:
                loop.call_soon_threadsafe(self._close_pushes)
            except RuntimeError:  # the loop has already ended
                pass
        if self._server is not None:
            self._server.should_exit = True
        if self._thread is not None:
            self._thread.join(timeout=STOP_TIMEOUT_S)
            if self._thread.is_alive():
                log.warning("web server thread did not end within %.0f s", STOP_TIMEOUT_S)
        if self._sock is not None:
            self._sock.close()
        self._loop = None

    def _close_pushes(self) -> None:
        for slot in (self._frames, self._statuses):
            if slot is not None:
                slot.close()

    # --- pushes: called from the encoder and pipeline threads, handed to the loop -----------------------------
    def _on_jpeg(self, _seq: int, jpeg: bytes) -> None:
        loop, frames = self._loop, self._frames
        if loop is None or frames is None:
            return
        part = multipart_chunk(jpeg)  # built once per frame for every viewer
        try:
            loop.call_soon_threadsafe(frames.publish, part)
        except RuntimeError:  # the loop has ended
            pass

    def _on_status(self, _status: OperatorStatus) -> None:
        loop = self._loop
        if loop is None or self._dirty_pending:  # one wake-up per push period, not one per frame
            return
        self._dirty_pending = True
        try:
            loop.call_soon_threadsafe(self._mark_dirty)
        except RuntimeError:
            pass

    def _mark_dirty(self) -> None:
        self._dirty_pending = False
        if self._dirty is not None:
            self._dirty.set()

    async def _pump_status(self) -> None:
        """Publishes one status message for every status socket: on a change, at most status_hz times a second,
        and at least once a second while anyone listens."""
        assert self._dirty is not None and self._statuses is not None
        period_s = 1.0 / self._cfg.status_hz
        while not self._statuses.closed:
            try:
                await asyncio.wait_for(self._dirty.wait(), IDLE_REPEAT_S)
            except asyncio.TimeoutError:
                pass
            self._dirty.clear()
            if self.status_clients and not self._statuses.closed:
                try:
                    self._statuses.publish(status_message(self._statuses.seq + 1, self.status_json()))
                except Exception:
                    log.exception("web: building the status failed")
            await asyncio.sleep(period_s)

    # --- the API ----------------------------------------------------------------------------------------------
    def status_json(self) -> dict[str, Any]:
        extra = dict(self._extra_status() if self._extra_status is not None else {})
        extra["video_encode_ms"] = self._encoder.encode_ms
        extra["video_clients"] = self.video_clients
        extra["status_clients"] = self.status_clients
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
        if path == "/api/mode":
            mode = body.get("mode")
            if not isinstance(mode, str) or not 0 < len(mode) <= 32:
                raise ValueError("mode must be a follow mode name, e.g. \"follow\" or \"orbit\"")
            self._control.set_follow_mode(mode)
            return f"follow mode {mode} (applies at the next follow start)"
        if path == "/api/reacquire":
            accept = body.get("accept")
            if not isinstance(accept, bool):
                raise ValueError("accept must be true or false")
            self._control.decide_reacquire(accept, "web")
            return "re-acquisition accepted" if accept else "re-acquisition rejected"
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

    def _build_app(self) -> Starlette:
        routes = [
            Route("/", self._page, methods=["GET"]),
            Route("/index.html", self._page, methods=["GET"]),
            Route("/static/{name}", self._static_file, methods=["GET"]),
            Route("/favicon.ico", self._favicon, methods=["GET"]),  # browsers ask for it whatever the page says
            Route("/api/info", self._info, methods=["GET"]),
            Route("/api/status", self._status, methods=["GET"]),
            Route("/snapshot.jpg", self._snapshot, methods=["GET"]),
            Route("/video.mjpg", self._video, methods=["GET"]),
            *(Route(path, self._control_request, methods=["POST"]) for path in CONTROL_PATHS),
            WebSocketRoute(STATUS_SOCKET_PATH, _AsgiEndpoint(self._status_socket)),
        ]

        async def not_found(_request: Request, _exc: Exception) -> Response:
            return _error(404, "not found")

        async def not_allowed(_request: Request, _exc: Exception) -> Response:
            return _error(405, "method not allowed")

        return Starlette(routes=routes, exception_handlers={404: not_found, 405: not_allowed},
                         middleware=[Middleware(WebGuard, rules=self._rules, access_of=access_of,
                                                refusals=self.refusals)])

    async def _page(self, _request: Request) -> Response:
        return self._file("index.html")

    async def _static_file(self, request: Request) -> Response:
        return self._file(request.path_params["name"])

    async def _favicon(self, _request: Request) -> Response:
        return self._file("favicon.svg")

    def _file(self, name: str) -> Response:
        if name not in STATIC_FILES:
            return _error(404, "not found")
        return Response(self._static[name], media_type=STATIC_FILES[name],
                        headers={"Content-Security-Policy": PAGE_CSP})

    async def _info(self, _request: Request) -> Response:
        return JSONResponse({"token_required": self.token_required, "public_video": self._cfg.public_video,
                             "status_hz": self._cfg.status_hz, "status_socket": STATUS_SOCKET_PATH})

    async def _status(self, _request: Request) -> Response:
        # polled status is built at most status_hz times a second, however many clients poll (the cap that keeps
        # pollers off the pipeline's locks); every poller in between gets the same body
        now = time.monotonic()
        cached = self._status_cache
        if cached is None or now - cached[0] >= 1.0 / self._cfg.status_hz:
            cached = self._status_cache = (now, bytes(JSONResponse(self.status_json()).body))
            self.status_builds += 1
        return Response(cached[1], media_type="application/json")

    async def _snapshot(self, _request: Request) -> Response:
        _, jpeg = self._encoder.latest()
        if jpeg is None:
            return _error(503, "no video yet")
        return Response(jpeg, media_type="image/jpeg")

    async def _video(self, request: Request) -> Response | MjpegStream:
        if request.method == "HEAD":
            return Response(b"", headers={k.decode(): v.decode() for k, v in mjpeg_headers()})
        if self.video_clients >= self._max_video_clients or self._frames is None:
            return _error(503, "too many video clients")
        self.video_clients += 1

        def ended() -> None:
            self.video_clients -= 1

        return MjpegStream(self._frames, ended)

    async def _control_request(self, request: Request) -> Response:
        path = request.url.path
        try:
            raw = await request.body()
            body = json.loads(raw.decode("utf-8")) if raw else {}
            if not isinstance(body, dict):
                raise ValueError("the body must be a JSON object")  # noqa: TRY004 - answered as 400
        except (ValueError, UnicodeDecodeError) as exc:
            return _error(400, f"bad JSON: {exc}")
        self._status_cache = None  # the next poll shows what this action did
        try:
            message = self.control_action(path, body)
        except ValueError as exc:  # bad input, or the pipeline's OperatorRefused (a ValueError with .reason)
            return _error(400, plain_error(getattr(exc, "reason", None) or str(exc)))
        except Exception as exc:  # noqa: BLE001 - the pipeline refused: tell the operator why
            log.warning("web: %s refused by the pipeline: %s", path, exc)
            return _error(409, plain_error(str(exc) or type(exc).__name__))
        client = request.client.host if request.client else "?"
        log.info("web: %s from %s: %s", path, client, message)
        self._mark_dirty()  # the status sockets hear of the change now
        return JSONResponse({"ok": True, "message": message, "status": self.status_json()})

    async def _status_socket(self, scope: Any, receive: Any, send: Any) -> None:
        assert self._statuses is not None
        self.status_clients += 1
        try:
            await serve_status_socket(scope, receive, send, self._statuses,
                                      lambda: status_message(self._statuses.seq, self.status_json()))
        finally:
            self.status_clients -= 1
