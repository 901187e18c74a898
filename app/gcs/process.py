"""The ground station in a process of its own (`gcs.process: true`, the default).
More in docs/module_notes.md (app.gcs.process).
"""
from __future__ import annotations

import logging
import math
import multiprocessing as mp
import os
import signal
import sys
import threading
import time
import traceback
from collections.abc import Callable
from typing import Any

import numpy as np

from app.errors import GcsError, OperatorRefused, PipelineError, StateError
from app.frame_ring import FrameRing
from app.gcs.config import GcsConfig, GcsConfigError
from app.operator import OperatorControl, OperatorStatus
from app.priority import WEB_NICE, lower_process_priority

log = logging.getLogger(__name__)

# the OperatorControl calls the ground station may forward (status, frames and listeners are served locally)
OPERATOR_CALLS = frozenset({"select_target", "start_follow", "set_follow_mode", "decide_reacquire", "stop_follow",
                            "clear_target", "abort"})
# states in which losing the ground station stops following (a lost-target hold may re-engage by itself)
_STOP_ON_LOSS_STATES = ("FOLLOWING", "LOST", "HOLDING")
# errors re-raised by their own type on the calling side; any other arrives as a GcsError naming it
_CALL_ERRORS: dict[str, Callable[[str], Exception]] = {
    "OperatorRefused": OperatorRefused, "ValueError": ValueError, "StateError": StateError,
    "PipelineError": PipelineError, "GcsError": GcsError, "GcsConfigError": GcsConfigError,
}


def _rebuild_error(kind: str, message: str, what: str) -> Exception:
    make = _CALL_ERRORS.get(kind)
    return make(message) if make is not None else GcsError(f"{what}: {kind}: {message}")


class _LogForwarder(logging.Handler):
    """In the ground-station process: each record goes up the pipe, formatted, for the control process's logs."""

    def __init__(self, send: Callable[[tuple], None]) -> None:
        super().__init__()
        self._send_msg = send

    def emit(self, record: logging.LogRecord) -> None:
        try:
            text = record.getMessage()
            if record.exc_info:
                text += "\n" + "".join(traceback.format_exception(*record.exc_info)).rstrip()
            self._send_msg(("log", {"name": record.name, "levelno": record.levelno, "levelname": record.levelname,
                                    "msg": text, "created": record.created, "threadName": record.threadName,
                                    "processName": "followme-gcs"}))
        except Exception:  # noqa: BLE001, S110 - the control process is gone: nothing to log to
            pass


# --- the ground-station process ---------------------------------------------------------------------------------
class RemoteControl:
    """OperatorControl inside the ground-station process: the newest status and frame come from the control
    process; operator calls go to it and wait (at most `call_timeout_s`) for its answer."""

    def __init__(self, down: Any, up: Any, initial: OperatorStatus, call_timeout_s: float = 10.0) -> None:
        self._down = down
        self._up = up
        self._status = initial
        self._listeners: list[Callable[[OperatorStatus], None]] = []
        self._send_lock = threading.Lock()  # sends on `up` (calls, log records, life-cycle messages)
        self._call_lock = threading.Lock()  # one call waits for its reply at a time
        self._frame_lock = threading.Lock()
        self._ring: FrameRing | None = None
        self._frame: np.ndarray | None = None
        self._frame_n = -1
        self._next_id = 0
        self.call_timeout_s = call_timeout_s
        self.closed = threading.Event()  # the control process said stop, or its pipe closed
        self._thread = threading.Thread(target=self._receive, name="gcs-receiver", daemon=True)

    def start(self) -> None:
        self._thread.start()

    def send(self, msg: tuple) -> None:
        with self._send_lock:
            self._up.send(msg)

    # --- what the parts read ------------------------------------------------------------------------------
    def status(self) -> OperatorStatus:
        return self._status

    def latest_annotated_frame(self) -> np.ndarray | None:
        with self._frame_lock:
            ring = self._ring
            if ring is None:
                return self._frame
            n = ring.written - 1
            if n < 0 or n == self._frame_n:
                return self._frame  # the same object while unchanged: the encoder encodes new frames only
            frame = ring.read(n)
            if frame is not None:  # None: lapped or being written (the writer is at most at the video's rate)
                self._frame, self._frame_n = frame, n
            return self._frame

    def add_status_listener(self, callback: Callable[[OperatorStatus], None]) -> None:
        self._listeners.append(callback)

    # --- what the parts ask -------------------------------------------------------------------------------
    def select_target(self, box_norm: tuple[float, float, float, float]) -> None:
        self._call("select_target", tuple(float(v) for v in box_norm))

    def start_follow(self) -> None:
        self._call("start_follow")

    def set_follow_mode(self, mode: str) -> None:
        self._call("set_follow_mode", mode)

    def decide_reacquire(self, accept: bool, by: str = "operator") -> None:
        self._call("decide_reacquire", bool(accept), by)

    def stop_follow(self) -> None:
        self._call("stop_follow")

    def clear_target(self) -> None:
        self._call("clear_target")

    def abort(self) -> None:
        self._call("abort")

    def _call(self, method: str, *args: Any) -> Any:
        with self._call_lock:
            self._next_id += 1
            call_id = self._next_id
            try:
                self.send(("call", call_id, method, args))
            except (OSError, ValueError) as exc:
                raise GcsError(f"{method}: the control process is gone ({exc})") from None
            deadline = time.monotonic() + self.call_timeout_s
            while True:
                remaining = deadline - time.monotonic()
                try:
                    if remaining <= 0 or not self._up.poll(remaining):
                        raise GcsError(f"{method}: the control process did not answer within "
                                       f"{self.call_timeout_s:g} s")
                    msg = self._up.recv()
                except (EOFError, OSError):
                    raise GcsError(f"{method}: the control process is gone") from None
                if msg[0] == "reply" and msg[1] == call_id:
                    break  # (a reply to a call that timed out earlier is dropped)
        if msg[2] == "ok":
            return msg[3]
        raise _rebuild_error(msg[3], msg[4], method)

    # --- from the control process -------------------------------------------------------------------------
    def _receive(self) -> None:
        try:
            while True:
                try:
                    msg = self._down.recv()
                except (EOFError, OSError):
                    return
                kind = msg[0]
                if kind == "status":
                    self._status = msg[1]
                    for callback in list(self._listeners):
                        try:
                            callback(msg[1])
                        except Exception:
                            log.exception("status listener failed")
                elif kind == "ring":
                    self._attach_ring(msg[1], msg[2], msg[3])
                elif kind == "stop":
                    return
        finally:
            self.closed.set()

    def _attach_ring(self, name: str, shape: tuple[int, ...], slots: int) -> None:
        try:
            ring = FrameRing(shape, slots, name=name)
        except FileNotFoundError:  # already replaced by a newer one (a later message names it)
            return
        with self._frame_lock:
            old, self._ring, self._frame_n = self._ring, ring, -1
        if old is not None:
            old.close()

    def close(self) -> None:
        with self._frame_lock:
            ring, self._ring = self._ring, None
        if ring is not None:
            ring.close()


def child_main(config: GcsConfig, down: Any, up: Any, initial: OperatorStatus, log_level: int) -> None:
    """The ground-station process: start the parts against a RemoteControl, report, serve until told to stop."""
    from app.gcs.services import start_in_process  # the web stack and pymavlink: in this child process only

    signal.signal(signal.SIGINT, signal.SIG_IGN)  # Ctrl-C reaches the whole group: the control process stops us
    lower_process_priority(WEB_NICE)  # before any thread starts: they all inherit it
    control = RemoteControl(down, up, initial)
    root = logging.getLogger()
    root.handlers[:] = [_LogForwarder(control.send)]
    root.setLevel(log_level)
    control.start()
    try:
        try:
            gcs = start_in_process(control, config)
        except BaseException as exc:  # noqa: BLE001 - reported; the control process raises it
            control.send(("failed", type(exc).__name__, str(exc)))
            return
        control.send(("started", {"web_url": gcs.web_url, "web_port": gcs.web_port,
                                  "mavlink_address": gcs.mavlink_address, "rtp_error": gcs.rtp_error}))
        control.closed.wait()
        gcs.stop()
        control.send(("stopped",))
    except (OSError, ValueError):  # the control process is gone
        pass
    finally:
        control.close()
    # Stopped cleanly: exit now, without the interpreter's finalization. Nothing is left to flush (logs went up the
    # pipe as they came; the parts closed their sockets), and at nice +10 beside busy nice-0 work, tearing down the
    # imported modules took 6 s here with 8 CPU-bound processes running (0.2 s for the stop itself), and over 60 s
    # once in CI: a child whose control process died must not linger that long.
    sys.stdout.flush()
    sys.stderr.flush()
    os._exit(0)


# --- the control process ----------------------------------------------------------------------------------------
class GroundStationProcess:
    """The control process's handle on the ground-station process; same surface as app.gcs.GroundStation
    (`web_url`, `web_port`, `mavlink_address`, `rtp_error`, `stop()`). See the module docstring."""

    START_TIMEOUT_S = 30.0
    STOP_TIMEOUT_S = 5.0
    STATUS_REFRESH_S = 0.5
    RING_SLOTS = 3

    def __init__(self, control: OperatorControl, config: GcsConfig) -> None:
        self._control = control
        self._config = config
        rtp = config.video.rtp
        self._frame_period_s = 1.0 / max(config.video.mjpeg_max_fps, rtp.fps if rtp.enabled else 0.0)
        self.web_url: str | None = None
        self.web_port: int | None = None
        self.mavlink_address: tuple[str, int] | None = None
        self.rtp_error: str | None = None
        self.exit_code: int | None = None  # set when the process ended
        self.lost = False  # it ended without being asked to (follow was stopped)
        self.counts = {"statuses": 0, "frames": 0, "calls": 0, "calls_failed": 0}
        self._pending: OperatorStatus | None = None
        self._woken = threading.Event()
        self._stopping = threading.Event()
        self._ring: FrameRing | None = None
        self._process: Any = None
        self._down: Any = None
        self._up: Any = None
        self._threads: list[threading.Thread] = []
        self._stopped = False

    @property
    def pid(self) -> int | None:
        """The ground-station process's id (None before start)."""
        return self._process.pid if self._process is not None else None

    # --- life cycle -------------------------------------------------------------------------------------------
    def start(self) -> None:
        ctx = mp.get_context("spawn")
        down_child, down = ctx.Pipe(duplex=False)
        up, up_child = ctx.Pipe(duplex=True)
        self._down, self._up = down, up
        try:
            self._process = ctx.Process(
                target=child_main, name="followme-gcs", daemon=True,
                args=(self._config, down_child, up_child, self._control.status(),
                      logging.getLogger().getEffectiveLevel()))
            self._process.start()
            down_child.close()
            up_child.close()
            info = self._wait_started()
        except BaseException:
            self._shutdown()
            raise
        self.web_url, self.web_port = info["web_url"], info["web_port"]
        self.mavlink_address, self.rtp_error = info["mavlink_address"], info["rtp_error"]
        self._threads = [threading.Thread(target=self._bridge, name="gcs-bridge", daemon=True),
                         threading.Thread(target=self._serve_calls, name="gcs-commands", daemon=True)]
        for thread in self._threads:
            thread.start()
        self._control.add_status_listener(self._on_status)

    def _wait_started(self) -> dict[str, Any]:
        deadline = time.monotonic() + self.START_TIMEOUT_S
        while True:
            remaining = deadline - time.monotonic()
            try:
                if remaining <= 0 or not self._up.poll(remaining):
                    raise GcsError(f"the ground-station process did not start within {self.START_TIMEOUT_S:g} s")
                msg = self._up.recv()
            except EOFError:
                self._process.join(timeout=1.0)
                raise GcsError(
                    f"the ground-station process ended before it was up (exit code {self._process.exitcode}; a "
                    "parent started from stdin cannot spawn one: run a file, or set gcs.process: false)") from None
            if msg[0] == "log":
                self._log(msg[1])
            elif msg[0] == "failed":
                raise _rebuild_error(msg[1], msg[2], "the ground station did not start")
            elif msg[0] == "started":
                return msg[1]

    def stop(self) -> None:
        """Stop the ground-station process (idempotent): it stops its parts, then exits; killed if it does not."""
        if self._stopped:
            return
        self._stopped = True
        self._shutdown()
        log.info("ground station stopped")

    def _shutdown(self) -> None:
        self._stopping.set()
        self._woken.set()
        bridge = self._threads[0] if self._threads else None
        if bridge is not None:
            bridge.join(timeout=2.0)  # the one writer of `down` until now
        try:
            self._down.send(("stop",))
        except (OSError, ValueError, AttributeError):
            pass
        proc = self._process
        if proc is not None:
            proc.join(timeout=self.STOP_TIMEOUT_S)
            for end in (proc.terminate, proc.kill):
                if proc.is_alive():
                    end()
                    proc.join(timeout=2.0)
            self.exit_code = proc.exitcode
        for thread in self._threads[1:]:
            if thread is not threading.current_thread():
                thread.join(timeout=2.0)
        for conn in (self._down, self._up):
            if conn is not None:
                conn.close()
        if self._ring is not None:
            self._ring.close()
            self._ring = None

    def __enter__(self) -> GroundStationProcess:  # noqa: PYI034 - py310 target: no typing.Self
        return self

    def __exit__(self, *_exc: object) -> None:
        self.stop()

    # --- statuses and frames down -------------------------------------------------------------------------
    def _on_status(self, status: OperatorStatus) -> None:
        """On the pipeline's thread, each frame: keep the reference, wake the bridge (nothing is pickled here)."""
        if not self._stopping.is_set():
            self._pending = status
            self._woken.set()

    def _bridge(self) -> None:
        last_status_s = -math.inf
        last_frame_s = -math.inf
        last_frame: object = None
        try:
            while not self._stopping.is_set():
                self._woken.wait(self._frame_period_s)
                self._woken.clear()
                if self._stopping.is_set():
                    return
                now = time.monotonic()
                status, self._pending = self._pending, None
                if status is None and now - last_status_s >= self.STATUS_REFRESH_S:
                    status = self._control.status()
                if status is not None:
                    self._down.send(("status", status))
                    self.counts["statuses"] += 1
                    last_status_s = now
                if now - last_frame_s >= self._frame_period_s:
                    frame = self._control.latest_annotated_frame()
                    if frame is not None and frame is not last_frame:
                        self._write_frame(frame)
                        last_frame, last_frame_s = frame, now
        except (OSError, ValueError, EOFError):  # the pipe closed: the process ended (the calls thread says why)
            return
        except Exception:
            log.exception("ground station: the status bridge failed")

    def _write_frame(self, frame: np.ndarray) -> None:
        if frame.dtype != np.uint8:
            return
        ring = self._ring
        if ring is None or ring.shape != frame.shape:
            ring = FrameRing(frame.shape, self.RING_SLOTS)
            self._down.send(("ring", ring.name, ring.shape, ring.slots))
            if self._ring is not None:
                self._ring.close()  # unlinked; the other process keeps its mapping until it has the new one
            self._ring = ring
        ring.write(np.ascontiguousarray(frame))
        self.counts["frames"] += 1

    # --- operator calls up --------------------------------------------------------------------------------
    def _serve_calls(self) -> None:
        while True:
            try:
                msg = self._up.recv()
            except (EOFError, OSError, ValueError):
                break
            if msg[0] == "call":
                try:
                    self._up.send(("reply", msg[1], *self._run_call(msg[2], msg[3])))
                except (OSError, ValueError):
                    break
            elif msg[0] == "log":
                self._log(msg[1])
            elif msg[0] == "stopped":
                break
        if not self._stopping.is_set():
            self._lost()

    def _run_call(self, method: str, args: tuple) -> tuple:
        self.counts["calls"] += 1
        if method not in OPERATOR_CALLS:
            self.counts["calls_failed"] += 1
            return ("error", "ValueError", f"unknown operator call {method!r} (allowed: {sorted(OPERATOR_CALLS)})")
        try:
            return ("ok", getattr(self._control, method)(*args))
        except OperatorRefused as exc:
            self.counts["calls_failed"] += 1
            return ("error", "OperatorRefused", exc.reason)
        except Exception as exc:  # noqa: BLE001 - the ground station tells the operator why
            self.counts["calls_failed"] += 1
            return ("error", type(exc).__name__, str(exc))

    def _lost(self) -> None:
        proc = self._process
        proc.join(timeout=1.0)
        # another thread joining at the same moment (stop()) may reap it first: its code then shows a moment later
        deadline = time.monotonic() + 1.0
        while proc.exitcode is None and time.monotonic() < deadline:
            time.sleep(0.01)
        self.exit_code = proc.exitcode
        self.lost = True
        log.error("ground station: its process ended unasked (exit code %s): the web page and the MAVLink camera "
                  "component are gone; follow stops (hold)", self.exit_code)
        try:
            if self._control.status().state in _STOP_ON_LOSS_STATES:
                self._control.stop_follow()
        except Exception:
            log.exception("ground station lost: stopping follow failed")

    @staticmethod
    def _log(fields: dict[str, Any]) -> None:
        record = logging.makeLogRecord(fields)
        logger = logging.getLogger(record.name)
        if logger.isEnabledFor(record.levelno):
            logger.handle(record)


def start_process(control: OperatorControl, config: GcsConfig) -> GroundStationProcess:
    """Start the ground station in its own process against `control`; raises GcsError / GcsConfigError (nothing
    left running) when it cannot start."""
    started_s = time.monotonic()
    gcs = GroundStationProcess(control, config)
    gcs.start()
    log.info("ground station up in its own process in %.0f ms: web %s, MAVLink %s",
             (time.monotonic() - started_s) * 1000.0, gcs.web_url,
             config.mavlink.gcs_url if config.mavlink.enabled else "off")
    return gcs


__all__ = ["OPERATOR_CALLS", "GroundStationProcess", "RemoteControl", "child_main", "start_process"]
