"""What the web server pushes to many clients at once, made once for all of them: the MJPEG parts (one JPEG
encode and one multipart part per frame) and the status messages of the status WebSocket.

Both live on the server's event loop as a `Latest` slot (the newest item and its sequence number): a slow client
skips to the newest item instead of queueing old ones, and nobody waits on anybody else.
"""
from __future__ import annotations

import asyncio
import json
import logging
from collections.abc import Callable
from typing import Any

from app.gcs.mjpeg import BOUNDARY, STREAM_START
from app.gcs.web_guard import Message, Receive, Scope, Send

log = logging.getLogger("app.gcs.web")

IDLE_REPEAT_S = 1.0  # no new item for this long (paused video, steady status): send the last one again


class Latest:
    """The newest item with a sequence number, on one event loop; `next()` waits for a newer one."""

    def __init__(self) -> None:
        self.seq = 0
        self.value: Any = None
        self.closed = False
        self._changed = asyncio.Event()

    def publish(self, value: Any) -> None:
        self.seq += 1
        self.value = value
        self._wake()

    def close(self) -> None:
        self.closed = True
        self._wake()

    def _wake(self) -> None:
        changed, self._changed = self._changed, asyncio.Event()
        changed.set()

    async def next(self, after_seq: int, timeout_s: float) -> tuple[int, Any] | None:
        """The newest item if it is newer than `after_seq` (waiting up to `timeout_s`), else None."""
        if self.seq <= after_seq and not self.closed:
            changed = self._changed
            try:
                await asyncio.wait_for(changed.wait(), timeout_s)
            except asyncio.TimeoutError:
                return None
        if self.closed or self.seq <= after_seq:
            return None
        return self.seq, self.value


async def _until_disconnect(receive: Receive, kind: str) -> None:
    while (await receive())["type"] != kind:
        pass


class _Follower:
    """One client following a `Latest` slot: the next newer item, or nothing once the client has gone (it reads
    the client's messages until the disconnect) or the slot has closed."""

    def __init__(self, slot: Latest, receive: Receive, disconnect: str) -> None:
        self._slot = slot
        self.seq = slot.seq
        self.gone = asyncio.ensure_future(_until_disconnect(receive, disconnect))

    @property
    def over(self) -> bool:
        return self.gone.done() or self._slot.closed

    async def next(self, timeout_s: float) -> Any:
        """The next newer item; None after `timeout_s`, on close, or when the client has gone."""
        waiter = asyncio.ensure_future(self._slot.next(self.seq, timeout_s))
        await asyncio.wait({waiter, self.gone}, return_when=asyncio.FIRST_COMPLETED)
        if not waiter.done():
            waiter.cancel()
            return None
        newer = waiter.result()
        if newer is None:
            return None
        self.seq, value = newer
        return value

    def close(self) -> None:
        self.gone.cancel()


class MjpegStream:
    """The ASGI response of /video.mjpg: STREAM_START, then each part of `frames` as it comes (the last one again
    after IDLE_REPEAT_S), until the client goes away or the server stops. `on_end` runs once either way."""

    def __init__(self, frames: Latest, on_end: Callable[[], None]) -> None:
        self._frames = frames
        self._on_end = on_end

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        follower = _Follower(self._frames, receive, "http.disconnect")
        try:
            await send({"type": "http.response.start", "status": 200, "headers": mjpeg_headers()})
            await send({"type": "http.response.body", "body": STREAM_START, "more_body": True})
            part = self._frames.value
            while not follower.over:
                if part is not None:
                    await send({"type": "http.response.body", "body": part, "more_body": True})
                part = (await follower.next(IDLE_REPEAT_S)) or part
            if not follower.gone.done():
                await send({"type": "http.response.body", "body": b"", "more_body": False})
        except OSError:  # the client went away while we wrote
            pass
        finally:
            follower.close()
            self._on_end()


def mjpeg_headers() -> list[tuple[bytes, bytes]]:
    return [(b"content-type", f"multipart/x-mixed-replace; boundary={BOUNDARY}".encode("ascii")),
            (b"connection", b"close")]


def status_message(seq: int, status: dict[str, Any]) -> str:
    """One message of the status WebSocket (server to page)."""
    return json.dumps({"type": "status", "seq": seq, "status": status})


async def serve_status_socket(scope: Scope, receive: Receive, send: Send, statuses: Latest,
                              first: Callable[[], str]) -> None:
    """The status WebSocket (the guard has already checked Host, Origin and token): the current status at once,
    then each status message published to `statuses` (the server publishes at least once a second while anyone
    listens), until either side closes. The client sends nothing; what it sends is ignored."""
    message: Message = await receive()
    if message["type"] != "websocket.connect":
        return
    await send({"type": "websocket.accept"})
    follower = _Follower(statuses, receive, "websocket.disconnect")
    try:
        await send({"type": "websocket.send", "text": first()})
        while not follower.over:
            text = await follower.next(2 * IDLE_REPEAT_S)
            if text is not None:
                await send({"type": "websocket.send", "text": text})
        if statuses.closed and not follower.gone.done():
            await send({"type": "websocket.close", "code": 1001, "reason": "server stopping"})
    except OSError:  # the client went away while we wrote
        pass
    finally:
        follower.close()
