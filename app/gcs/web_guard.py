"""The web page's security rules as one ASGI middleware, applied before any route runs: the Host check (DNS
rebinding), the access token, the Origin check (CSRF, cross-site WebSocket), JSON-only control requests and the
body limit; it also adds the no-store / nosniff / no-framing headers and logs each request with the token redacted.
"""
from __future__ import annotations

import asyncio
import enum
import hmac
import json
import logging
import math
import re
import threading
import time
from collections.abc import Awaitable, Callable, MutableMapping
from dataclasses import dataclass
from typing import Any
from urllib.parse import parse_qs, urlsplit

from uvicorn.protocols.http.h11_impl import H11Protocol

log = logging.getLogger("app.gcs.web")

Scope = MutableMapping[str, Any]
Message = MutableMapping[str, Any]
Receive = Callable[[], Awaitable[Message]]
Send = Callable[[Message], Awaitable[None]]
ASGIApp = Callable[[Scope, Receive, Send], Awaitable[None]]

MAX_BODY_BYTES = 4096
BODY_TIMEOUT_S = 10.0  # a client that stops sending mid-body does not hold its connection for long
HEAD_TIMEOUT_S = 10.0  # nor one that connects and never sends a whole request head
LOOPBACK_BINDS = ("127.0.0.1", "localhost", "::1")
LOOPBACK_HOSTS = ("127.0.0.1", "localhost", "[::1]", "::1")
SAFE_METHODS = ("GET", "HEAD")
SECURITY_HEADERS = ((b"cache-control", b"no-store"), (b"x-content-type-options", b"nosniff"),
                    (b"x-frame-options", b"DENY"))
_TOKEN_IN_QUERY = re.compile(r"token=[^&\s\"]*")


class Access(enum.Enum):
    """Who may use a path. CONTROL is the default for any path not listed (default deny)."""

    PUBLIC = "public"  # the page, its static files, /api/info: no token (they hold no secret)
    CONTROL = "control"  # control, status and the status socket: the token when one is configured
    VIEW = "view"  # video and snapshot: the token unless web.public_video; may come as ?token= (an <img> src)


@dataclass(frozen=True)
class AccessRules:
    """The pure decisions; `WebGuard` applies them to each request."""

    bind: str
    token: str | None  # None: no token configured (only allowed on a loopback bind)
    public_video: bool = False

    @property
    def token_required(self) -> bool:
        return self.token is not None

    def token_ok(self, presented: str | None) -> bool:
        if self.token is None:
            return True
        return presented is not None and hmac.compare_digest(presented.encode(), self.token.encode())

    def host_ok(self, host_header: str | None) -> bool:
        """On loopback the Host must name the loopback (a DNS-rebinding page sends its own name)."""
        if self.bind not in LOOPBACK_BINDS and self.token is not None:
            return True  # reachable by name on a network: the token is the guard
        if not host_header:
            return False
        host = host_header.rsplit(":", 1)[0] if not host_header.endswith("]") else host_header
        return host.lower() in LOOPBACK_HOSTS or host == self.bind

    @staticmethod
    def origin_ok(origin: str | None, host_header: str | None) -> bool:
        """A browser names the page that sends a request; it must be this server (no Origin: not a browser)."""
        if not origin:
            return True
        return urlsplit(origin).netloc.lower() == (host_header or "").lower()

    def needs_token(self, access: Access) -> bool:
        if access is Access.PUBLIC:
            return False
        if access is Access.VIEW and self.public_video:
            return False
        return self.token_required


class HeadDeadlineProtocol(H11Protocol):
    """uvicorn's h11 protocol, closing a connection whose first request head has not arrived within
    HEAD_TIMEOUT_S (uvicorn has no such timeout; after a response its keep-alive timeout takes over)."""

    def connection_made(self, transport: asyncio.Transport) -> None:  # type: ignore[override]
        super().connection_made(transport)
        self._head_deadline = self.loop.call_later(HEAD_TIMEOUT_S, self._head_too_slow)

    def _head_too_slow(self) -> None:
        if self.cycle is None and not self.transport.is_closing():
            log.debug("web %s: no request head within %.0f s, closed", (self.client or ("?",))[0], HEAD_TIMEOUT_S)
            self.transport.close()

    def connection_lost(self, exc: Exception | None) -> None:
        self._head_deadline.cancel()
        super().connection_lost(exc)


class Refusals:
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


def redact(text: str) -> str:
    """The token never reaches a log line."""
    return _TOKEN_IN_QUERY.sub("token=<redacted>", text)


class RedactTokens(logging.Filter):
    """On the server's own loggers (uvicorn logs a WebSocket's path with its query at INFO)."""

    def filter(self, record: logging.LogRecord) -> bool:
        text = record.getMessage()
        if "token=" in text:
            record.msg, record.args = redact(text), None
        return True


def redact_server_logs() -> None:
    """Idempotent: the uvicorn loggers get one RedactTokens filter each."""
    for name in ("uvicorn.error", "uvicorn.access"):
        logger = logging.getLogger(name)
        if not any(isinstance(f, RedactTokens) for f in logger.filters):
            logger.addFilter(RedactTokens())


def _canonical(name: bytes) -> bytes:
    """`Content-Type`, not `content-type`: names are case-insensitive, but the usual spelling spares clients
    (and scripts reading headers into a dict) a surprise."""
    return b"-".join(part[:1].upper() + part[1:].lower() for part in name.split(b"-"))


def _headers(scope: Scope) -> dict[str, str]:
    out: dict[str, str] = {}
    for key, value in scope.get("headers", []):
        out.setdefault(key.decode("latin-1").lower(), value.decode("latin-1"))
    return out


def presented_token(headers: dict[str, str], query: str, allow_query: bool) -> str | None:
    auth = headers.get("authorization", "")
    if auth.startswith("Bearer "):
        return auth[len("Bearer "):].strip()
    if headers.get("x-followme-token"):
        return headers["x-followme-token"].strip()
    if allow_query:
        values = parse_qs(query).get("token")
        if values:
            return values[0]
    return None


class WebGuard:
    """ASGI middleware: refuses (and logs) what the rules refuse, otherwise hands the request on, with a POST's
    body already read (bounded) so that the routes never see more than MAX_BODY_BYTES."""

    def __init__(self, app: ASGIApp, rules: AccessRules, access_of: Callable[[str], Access],
                 refusals: Refusals) -> None:
        self._app = app
        self._rules = rules
        self._access_of = access_of
        self._refusals = refusals

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] not in ("http", "websocket"):
            await self._app(scope, receive, send)
            return
        headers = _headers(scope)
        websocket = scope["type"] == "websocket"
        method = "WEBSOCKET" if websocket else scope["method"]
        path = scope["path"]
        query = scope.get("query_string", b"").decode("latin-1")
        client = str((scope.get("client") or ("?", 0))[0])
        access = self._access_of(path)
        logged = False

        def log_access(outcome: object) -> None:
            # as the answer starts, before the client can have it: a test (or a person) reading the log just
            # after the answer finds the line there
            nonlocal logged
            if not logged:
                logged = True
                log.debug("web %s: %s %s%s %s", client, method, path, f"?{redact(query)}" if query else "", outcome)

        async def send_logged(message: Message) -> None:
            kind = message["type"]
            if kind in ("http.response.start", "websocket.http.response.start"):
                log_access(message["status"])
            elif kind == "websocket.accept":
                log_access(101)
            elif kind == "websocket.close":
                log_access(f"closed {message.get('code', 1000)}")
            await send(message)

        async def refuse(code: int, reason: str, close: bool = False) -> None:
            self._refusals.log(client, reason, path)
            await _answer(scope, send_logged, code, {"ok": False, "error": reason}, close)

        async def send_secured(message: Message) -> None:
            if message["type"] == "http.response.start":
                present = {k.lower() for k, _ in message.get("headers", [])}
                headers = list(message.get("headers", [])) + [(k, v) for k, v in SECURITY_HEADERS if k not in present]
                message["headers"] = [(_canonical(k), v) for k, v in headers]
            await send_logged(message)

        try:
            if not self._rules.host_ok(headers.get("host")):
                await refuse(403, "Host header is not this server (DNS rebinding?)")
                return
            unsafe = websocket or method not in SAFE_METHODS
            if unsafe and not websocket:
                length = headers.get("content-length", "0")
                if not length.isdigit() or int(length) > MAX_BODY_BYTES:
                    await refuse(413, "bad or too large Content-Length", close=True)
                    return
            if self._rules.needs_token(access) and not self._rules.token_ok(
                    presented_token(headers, query, allow_query=access is Access.VIEW or websocket)):
                await refuse(401, "missing or wrong token")
                return
            if unsafe and not self._rules.origin_ok(headers.get("origin"), headers.get("host")):
                await refuse(403, f"cross-site request from {headers.get('origin')}")
                return
            if websocket:
                await self._app(scope, receive, send_logged)
                return
            if unsafe:
                if headers.get("content-type", "").split(";")[0].strip().lower() != "application/json":
                    await refuse(415, "control requests must be application/json")
                    return
                try:
                    body = await asyncio.wait_for(_read_body(receive), BODY_TIMEOUT_S)
                except asyncio.TimeoutError:  # py3.10: not yet the built-in TimeoutError
                    await refuse(408, "the request body did not arrive in time", close=True)
                    return
                except _TooLarge:
                    await refuse(413, "request body too large", close=True)
                    return
                if body is None:
                    return  # the client went away
                receive = _replay(body, receive)
            await self._app(scope, receive, send_secured)
        finally:
            log_access("-")  # no answer (the client went away)


class _TooLarge(Exception):
    pass


async def _read_body(receive: Receive) -> bytes | None:
    chunks, size = [], 0
    while True:
        message = await receive()
        if message["type"] == "http.disconnect":
            return None
        chunk = message.get("body", b"")
        size += len(chunk)
        if size > MAX_BODY_BYTES:
            raise _TooLarge
        chunks.append(chunk)
        if not message.get("more_body", False):
            return b"".join(chunks)


def _replay(body: bytes, receive: Receive) -> Receive:
    sent = False

    async def replay() -> Message:
        nonlocal sent
        if not sent:
            sent = True
            return {"type": "http.request", "body": body, "more_body": False}
        return await receive()  # what comes next is the disconnect

    return replay


async def _answer(scope: Scope, send: Send, code: int, data: dict[str, Any], close: bool) -> None:
    body = json.dumps(data).encode("utf-8")
    headers = [(b"content-type", b"application/json"), (b"content-length", str(len(body)).encode()),
               *SECURITY_HEADERS]
    if close:
        headers.append((b"connection", b"close"))
    headers = [(_canonical(k), v) for k, v in headers]
    if scope["type"] == "websocket":
        # the WebSocket denial-response extension answers the handshake with this HTTP status; without it the
        # handshake is closed (which the server answers with 403)
        if "websocket.http.response" in scope.get("extensions", {}):
            await send({"type": "websocket.http.response.start", "status": code, "headers": headers})
            await send({"type": "websocket.http.response.body", "body": body})
        else:
            await send({"type": "websocket.close", "code": 1008})
        return
    await send({"type": "http.response.start", "status": code, "headers": headers})
    await send({"type": "http.response.body", "body": body})
