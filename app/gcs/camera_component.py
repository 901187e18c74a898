"""The MAVLink camera component with visual tracking: HEARTBEAT (MAV_TYPE_CAMERA), CAMERA_INFORMATION with the
tracking capability flags, MAV_CMD_CAMERA_TRACK_RECTANGLE / TRACK_POINT / STOP_TRACKING with COMMAND_ACK, and a
CAMERA_TRACKING_IMAGE_STATUS stream (20 Hz default, MAV_CMD_SET_MESSAGE_INTERVAL changes it).
More in docs/module_notes.md (app.gcs.camera_component).
"""
from __future__ import annotations

import logging
import math
import queue
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field

from pymavlink.dialects.v20 import common as mav2

from app.gcs.camera_commands import (
    Reply,
    as_int,
    camera_id_matches,
    check_message_interval,
    check_track_point,
    check_track_rectangle,
    point_to_box_norm,
)
from app.gcs.camera_messages import (
    CAMERA_CAPTURE_STATUS_ID,
    CAMERA_INFORMATION_ID,
    CAMERA_MESSAGE_IDS,
    CAMERA_SETTINGS_ID,
    CANDIDATE_TEXT,
    HEARTBEAT_ID,
    NAN,
    OUTRUN_TEXT,
    TRACKING_STATUS_ID,
    VIDEO_STREAM_INFORMATION_ID,
    VideoStreamInfo,
    candidate_box,
    frame_size,
    has_box,
    on_candidate,
    outrun_active,
    send_camera_information,
    send_camera_settings,
    send_capture_status,
    send_heartbeat,
    send_video_stream_information,
    tracking_status_fields,
)
from app.gcs.config import GcsError, MavlinkConfig
from app.gcs.signing import apply_signing, load_signing_key
from app.gcs.transport import Transport
from app.operator import OperatorControl, OperatorStatus

log = logging.getLogger(__name__)

# what tests and the ground-station wiring import from here
__all__ = ["CameraComponent", "ComponentCounters", "Reply", "VideoStreamInfo", "point_to_box_norm"]

NO_TARGET_STATES = ("DISCONNECTED", "CONNECTED", "AWAITING_TARGET")  # the selection mode is forgotten here
MAX_PEERS_PER_LINK = 32
_TRACK_COMMANDS = (
    mav2.MAV_CMD_CAMERA_TRACK_RECTANGLE,
    mav2.MAV_CMD_CAMERA_TRACK_POINT,
    mav2.MAV_CMD_CAMERA_STOP_TRACKING,
    mav2.MAV_CMD_REQUEST_CAMERA_INFORMATION,
    mav2.MAV_CMD_REQUEST_CAMERA_SETTINGS,
    mav2.MAV_CMD_REQUEST_CAMERA_CAPTURE_STATUS,
)
_GENERIC_COMMANDS = (mav2.MAV_CMD_SET_MESSAGE_INTERVAL, mav2.MAV_CMD_REQUEST_MESSAGE)


@dataclass
class ComponentCounters:
    """Counters for logs, tests and the status page."""

    packets: int = 0
    bad_packets: int = 0
    refused_unsigned: int = 0
    refused_system_id: int = 0
    accepted: int = 0
    denied: int = 0
    failed: int = 0
    handler_errors: int = 0


class _Writer:
    """The `file` of a pymavlink encoder: hands each packed packet to a link's send function."""

    def __init__(self, send: Callable[[bytes], None]) -> None:
        self._send = send

    def write(self, data: bytes) -> None:
        self._send(bytes(data))


@dataclass
class _Link:
    name: str
    encoder: mav2.MAVLink
    transport: Transport | None = None
    parsers: dict = field(default_factory=dict)
    last_gcs_heartbeat_s: float | None = None


class _LogLimiter:
    """At most one log line per key every `period_s`, saying how many were held back: a flood cannot flood logs."""

    def __init__(self, period_s: float = 5.0) -> None:
        self._period_s = period_s
        self._last: dict[str, tuple[float, int]] = {}

    def warning(self, key: str, text: str, *args: object) -> None:
        now = time.monotonic()
        last, held = self._last.get(key, (-math.inf, 0))
        if now - last >= self._period_s:
            suffix = f" (+{held} similar)" if held else ""
            log.warning(text + suffix, *args)
            self._last[key] = (now, 0)
        else:
            self._last[key] = (last, held + 1)


class CameraComponent:
    """One camera component on any number of links. Thread-safe; `start()` runs its threads, `stop()` ends them."""

    def __init__(
        self,
        control: OperatorControl,
        config: MavlinkConfig,
        clock: Callable[[], float] = time.monotonic,
        video_stream: VideoStreamInfo | None = None,
    ) -> None:
        self._control = control
        self._cfg = config
        self._clock = clock
        self._video_stream = video_stream
        self._boot_s = clock()
        self._lock = threading.RLock()  # guards encoders, parsers, the shared signing state and the tracking mode
        self._links: list[_Link] = []
        self._threads: list[threading.Thread] = []
        self._stop = threading.Event()
        self._wake = threading.Event()
        self._hook_queue: queue.Queue = queue.Queue(maxsize=256)
        self._vehicle_hooks: list[tuple[object, Callable]] = []
        self.counters = ComponentCounters()
        self._limiter = _LogLimiter()
        self._signing: mav2.MAVLinkSigning | None = None
        self._require_signed = False
        if config.signing.key_file is not None:
            key = load_signing_key(config.signing.key_file)
            probe = mav2.MAVLink(None)
            apply_signing(probe, key, config.signing.link_id)
            self._signing = probe.signing  # one state for every encoder / parser: replay checks span all links
            self._require_signed = config.signing.require_signed_commands
        self._status_interval_s: float | None = (
            1.0 / config.tracking_status_hz if config.tracking_status_hz > 0 else None
        )
        self._mode = mav2.CAMERA_TRACKING_MODE_NONE
        self._point_radius_norm = NAN
        self._follow_pending = False
        self._candidate_announced = False  # STATUSTEXT said for the waiting re-acquisition candidate
        self._outrun_announced = False  # STATUSTEXT said for the outrun episode under way

    # --- links ------------------------------------------------------------------------------------------------
    def _encoder(self, send: Callable[[bytes], None]) -> mav2.MAVLink:
        encoder = mav2.MAVLink(_Writer(send), srcSystem=self._cfg.system_id, srcComponent=self._cfg.component_id)
        if self._signing is not None:
            encoder.signing = self._signing
        return encoder

    def add_transport(self, transport: Transport) -> None:
        """Serve the component on an own ground-station link (before or after start())."""
        link = _Link(name=transport.name, encoder=self._encoder(transport.send), transport=transport)
        with self._lock:
            self._links.append(link)
        if self._threads:
            self._start_thread(self._recv_loop, f"gcs-mavlink-rx-{transport.name}", link)

    def attach_vehicle_connection(self, conn: object) -> None:
        """Also serve the component on a pymavlink (mavutil) vehicle connection that the application reads.

        We send through `conn.write` with our own encoder (our component id, our sequence, our signing) and see
        the messages the application's reader decodes through `conn.message_hooks`; commands are queued to our
        own thread so the application's reader is never held up.
        """
        if not hasattr(conn, "write") or not hasattr(conn, "message_hooks"):
            raise GcsError("vehicle_mavlink must be a pymavlink mavutil connection (with write and message_hooks)")
        link = _Link(name="vehicle", encoder=self._encoder(conn.write))  # type: ignore[attr-defined]
        with self._lock:
            self._links.append(link)

        def hook(_conn: object, msg: object) -> None:
            try:
                if msg.get_type() in ("COMMAND_LONG", "COMMAND_INT"):  # type: ignore[attr-defined]
                    self._hook_queue.put_nowait((link, msg))
            except queue.Full:
                self._limiter.warning("hookq", "camera component: vehicle-link command queue full, dropping")
            except Exception:  # noqa: BLE001 - never raise into the application's reader
                self.counters.handler_errors += 1

        conn.message_hooks.append(hook)  # type: ignore[attr-defined]
        self._vehicle_hooks.append((conn, hook))

    # --- threads ----------------------------------------------------------------------------------------------
    def _start_thread(self, target: Callable, name: str, *args: object) -> None:
        thread = threading.Thread(target=target, args=args, name=name, daemon=True)
        thread.start()
        self._threads.append(thread)

    def start(self) -> None:
        if self._threads:
            return
        self._start_thread(self._send_loop, "gcs-mavlink-tx")
        self._start_thread(self._hook_loop, "gcs-mavlink-vehicle")
        with self._lock:
            links = [lk for lk in self._links if lk.transport is not None]
        for link in links:
            self._start_thread(self._recv_loop, f"gcs-mavlink-rx-{link.name}", link)
        log.info(
            "MAVLink camera component %d/%d on %s (signing %s, GCS ids %s)",
            self._cfg.system_id, self._cfg.component_id, ", ".join(lk.name for lk in self._links) or "no link",
            "on" if self._signing is not None else "off", list(self._cfg.allowed_gcs_system_ids),
        )

    def stop(self) -> None:
        self._stop.set()
        self._wake.set()
        for conn, hook in self._vehicle_hooks:
            try:
                conn.message_hooks.remove(hook)  # type: ignore[attr-defined]
            except ValueError:
                pass
        for thread in self._threads:
            thread.join(timeout=2.0)
        with self._lock:
            for link in self._links:
                if link.transport is not None:
                    link.transport.close()

    def _recv_loop(self, link: _Link) -> None:
        assert link.transport is not None
        while not self._stop.is_set():
            try:
                chunks = link.transport.recv(0.1)
            except OSError as exc:  # a socket that broke: log and keep serving the others
                self._limiter.warning("recv" + link.name, "camera component: receive on %s failed: %s", link.name, exc)
                self._stop.wait(0.1)
                continue
            for peer, data in chunks:
                self.handle_bytes(link, peer, data)

    def _hook_loop(self) -> None:
        while not self._stop.is_set():
            try:
                link, msg = self._hook_queue.get(timeout=0.1)
            except queue.Empty:
                continue
            self.handle_message(link, msg)

    def _send_loop(self) -> None:
        next_heartbeat_s = self._clock()
        next_status_s = self._clock()
        while not self._stop.is_set():
            now = self._clock()
            if now >= next_heartbeat_s:
                self._broadcast(self._send_heartbeat)
                next_heartbeat_s = now + 1.0 / self._cfg.heartbeat_hz
            interval = self._status_interval_s
            if interval is None:
                next_status_s = math.inf
            elif now >= next_status_s:
                self._broadcast(self._send_tracking_status)
                next_status_s += interval
                if next_status_s < now:  # fell behind (loaded machine): no burst to catch up
                    next_status_s = now + interval
            self._announce_candidate()
            self._announce_outrun()
            self._wake.wait(timeout=max(0.0, min(min(next_heartbeat_s, next_status_s) - self._clock(), 0.5)))
            if self._wake.is_set():  # the rate changed: start the new cadence now
                self._wake.clear()
                next_status_s = self._clock()

    def _announce_candidate(self) -> None:
        """STATUSTEXT once for each re-acquisition candidate that starts waiting for the operator."""
        waiting = candidate_box(self._control.status()) is not None
        if waiting and not self._candidate_announced:
            self._broadcast(lambda link: link.encoder.statustext_send(mav2.MAV_SEVERITY_NOTICE,
                                                                      CANDIDATE_TEXT.encode("ascii")))
        self._candidate_announced = waiting

    def _announce_outrun(self) -> None:
        """STATUSTEXT (warning) once for each episode of the target outrunning the vehicle."""
        active = outrun_active(self._control.status())
        if active and not self._outrun_announced:
            self._broadcast(lambda link: link.encoder.statustext_send(mav2.MAV_SEVERITY_WARNING,
                                                                      OUTRUN_TEXT.encode("ascii")))
        self._outrun_announced = active

    def _broadcast(self, send: Callable[[_Link], None]) -> None:
        with self._lock:
            links = list(self._links)
        for link in links:
            try:
                send(link)
            except Exception as exc:  # noqa: BLE001 - one broken link must not stop the stream on the others
                self._limiter.warning("send" + link.name, "camera component: send on %s failed: %s", link.name, exc)

    # --- input ------------------------------------------------------------------------------------------------
    def handle_bytes(self, link: _Link, peer: object, data: bytes) -> None:
        """Parse bytes from one peer with that peer's own parser; never raises."""
        with self._lock:
            parser = link.parsers.get(peer)
            if parser is None:
                if len(link.parsers) >= MAX_PEERS_PER_LINK:
                    link.parsers.pop(next(iter(link.parsers)))
                parser = mav2.MAVLink(None, srcSystem=self._cfg.system_id, srcComponent=self._cfg.component_id)
                parser.robust_parsing = True
                if self._signing is not None:
                    parser.signing = self._signing
                link.parsers[peer] = parser
            try:
                messages = parser.parse_buffer(data) or []
            except Exception as exc:  # noqa: BLE001 - hostile bytes: drop this parser's state and go on
                self.counters.bad_packets += 1
                log.debug("camera component: parse error from %s: %s", peer, exc)
                link.parsers.pop(peer, None)
                return
            if link.transport is not None and link.transport.datagram and parser.buf_len() > 0:
                # a UDP datagram ended inside a packet: it was garbled or truncated. Forget the partial packet
                # so that it cannot swallow the next datagram's good packets.
                self.counters.bad_packets += 1
                link.parsers.pop(peer, None)
        for msg in messages:
            self.handle_message(link, msg)

    def handle_message(self, link: _Link, msg: object) -> None:
        """Act on one decoded message; never raises."""
        try:
            self._handle_message(link, msg)
        except Exception:
            self.counters.handler_errors += 1
            log.exception("camera component: error handling %s on %s", getattr(msg, "get_type", lambda: "?")(),
                          link.name)

    def _handle_message(self, link: _Link, msg: object) -> None:
        kind = msg.get_type()  # type: ignore[attr-defined]
        self.counters.packets += 1
        if kind == "BAD_DATA":
            self.counters.bad_packets += 1
            return
        if kind == "HEARTBEAT":
            if msg.get_srcSystem() in self._cfg.allowed_gcs_system_ids:  # type: ignore[attr-defined]
                link.last_gcs_heartbeat_s = self._clock()
            return
        if kind not in ("COMMAND_LONG", "COMMAND_INT"):
            return
        if msg.target_system not in (0, self._cfg.system_id):  # type: ignore[attr-defined]
            return
        targeted = msg.target_component == self._cfg.component_id  # type: ignore[attr-defined]
        if not targeted and msg.target_component != 0:  # type: ignore[attr-defined]
            return
        command = int(msg.command)  # type: ignore[attr-defined]
        ours = command in _TRACK_COMMANDS or (
            command in _GENERIC_COMMANDS and (targeted or as_int(msg.param1) in CAMERA_MESSAGE_IDS)  # type: ignore
        )
        if not ours and not targeted:
            return  # a broadcast for someone else (the autopilot answers it)
        src_system, src_component = msg.get_srcSystem(), msg.get_srcComponent()  # type: ignore[attr-defined]
        if src_system not in self._cfg.allowed_gcs_system_ids:
            self.counters.refused_system_id += 1
            self._limiter.warning(
                f"sysid{src_system}", "camera component: ignored command %d from system id %d (allowed: %s)",
                command, src_system, list(self._cfg.allowed_gcs_system_ids))
            return
        if self._require_signed and not msg.get_signed():  # type: ignore[attr-defined]
            self.counters.refused_unsigned += 1
            self._limiter.warning(
                f"unsigned{src_system}", "camera component: ignored unsigned or badly signed command %d from %d/%d",
                command, src_system, src_component)
            return
        if kind == "COMMAND_INT" or not ours:
            reply = Reply(mav2.MAV_RESULT_UNSUPPORTED, 0, "")
            after = None
        else:
            reply, after = self._dispatch(command, msg)
        if reply is None:
            return  # addressed to another camera
        if reply.result == mav2.MAV_RESULT_ACCEPTED:
            self.counters.accepted += 1
        elif reply.result in (mav2.MAV_RESULT_DENIED, mav2.MAV_RESULT_TEMPORARILY_REJECTED):
            self.counters.denied += 1
        elif reply.result == mav2.MAV_RESULT_FAILED:
            self.counters.failed += 1
        with self._lock:
            link.encoder.command_ack_send(command, reply.result, 0, reply.param2, src_system, src_component)
            if reply.text:
                severity = mav2.MAV_SEVERITY_INFO if reply.result == mav2.MAV_RESULT_ACCEPTED \
                    else mav2.MAV_SEVERITY_WARNING
                link.encoder.statustext_send(severity, reply.text[:50].encode("ascii", "replace"))
        if reply.result != mav2.MAV_RESULT_ACCEPTED:
            log.info("camera component: command %d from %d refused (%d): %s", command, src_system,
                     reply.result, reply.text)
        if after is not None:
            after(link)
        if self._follow_pending:
            self._follow_pending = False
            self._start_thread(self._follow_when_locked, "gcs-follow-on-track", self._links_snapshot())

    # --- commands ---------------------------------------------------------------------------------------------
    def _dispatch(self, command: int, msg: object) -> tuple[Reply | None, Callable[[_Link], None] | None]:
        p = [float(getattr(msg, f"param{i}")) for i in range(1, 8)]
        cid = self._cfg.component_id
        if command == mav2.MAV_CMD_CAMERA_TRACK_RECTANGLE:
            match = camera_id_matches(p[4], cid)
            if match is None:
                return Reply(mav2.MAV_RESULT_DENIED, 5, "track rect: bad camera id"), None
            return (self._track_rectangle(p[0], p[1], p[2], p[3]) if match else None), None
        if command == mav2.MAV_CMD_CAMERA_TRACK_POINT:
            match = camera_id_matches(p[3], cid)
            if match is None:
                return Reply(mav2.MAV_RESULT_DENIED, 4, "track point: bad camera id"), None
            return (self._track_point(p[0], p[1], p[2]) if match else None), None
        if command == mav2.MAV_CMD_CAMERA_STOP_TRACKING:
            match = camera_id_matches(p[0], cid)
            if match is None:
                return Reply(mav2.MAV_RESULT_DENIED, 1, "stop tracking: bad camera id"), None
            return (self._stop_tracking() if match else None), None
        if command == mav2.MAV_CMD_REQUEST_CAMERA_INFORMATION:
            if p[0] == 1.0:
                return Reply(mav2.MAV_RESULT_ACCEPTED), self._send_camera_information
            if p[0] == 0.0:
                return Reply(mav2.MAV_RESULT_ACCEPTED), None
            return Reply(mav2.MAV_RESULT_DENIED, 1, "camera info: param1 must be 0 or 1"), None
        if command == mav2.MAV_CMD_REQUEST_CAMERA_SETTINGS:
            return Reply(mav2.MAV_RESULT_ACCEPTED), self._send_camera_settings
        if command == mav2.MAV_CMD_REQUEST_CAMERA_CAPTURE_STATUS:
            return Reply(mav2.MAV_RESULT_ACCEPTED), self._send_capture_status
        if command == mav2.MAV_CMD_REQUEST_MESSAGE:
            return self._request_message(p[0])
        if command == mav2.MAV_CMD_SET_MESSAGE_INTERVAL:
            return self._set_message_interval(p[0], p[1]), None
        return Reply(mav2.MAV_RESULT_UNSUPPORTED), None

    def _track_rectangle(self, x1: float, y1: float, x2: float, y2: float) -> Reply:
        width_px, height_px = frame_size(self._control.status())
        checked = check_track_rectangle(x1, y1, x2, y2, width_px, height_px, self._cfg.min_box_px)
        if isinstance(checked, Reply):
            return checked
        return self._select(checked, mav2.CAMERA_TRACKING_MODE_RECTANGLE, NAN)

    def _track_point(self, x: float, y: float, radius: float) -> Reply:
        width_px, height_px = frame_size(self._control.status())
        checked = check_track_point(x, y, radius, width_px, height_px, self._cfg.min_box_px)
        if isinstance(checked, Reply):
            return checked
        return self._select(checked, mav2.CAMERA_TRACKING_MODE_POINT, radius)

    def _select(self, box_norm: tuple[float, float, float, float], mode: int, radius: float) -> Reply:
        if on_candidate(self._control.status(), box_norm):  # the operator takes the re-acquisition candidate
            try:
                self._control.decide_reacquire(True, "mavlink")
            except Exception as exc:  # noqa: BLE001 - it expired meanwhile: say why
                return Reply(mav2.MAV_RESULT_FAILED, 0, f"reacquire: {exc}")
            return Reply(mav2.MAV_RESULT_ACCEPTED, 0, "followme: candidate accepted")
        try:
            self._control.select_target(box_norm)
        except ValueError as exc:
            return Reply(mav2.MAV_RESULT_DENIED, 0, f"track: {exc}")
        except Exception as exc:  # noqa: BLE001 - the pipeline refused (wrong state, no frame): say why
            return Reply(mav2.MAV_RESULT_FAILED, 0, f"track: {exc}")
        with self._lock:
            self._mode = mode
            self._point_radius_norm = radius
        log.info("camera component: target selected %s (mode %d)", tuple(round(v, 4) for v in box_norm), mode)
        if self._cfg.follow_on_track:
            # the pipeline locks on at its next frame: engage follow from a helper thread once it has
            # (started after the ACK went out, so the pilot sees ACK first, then any follow problem)
            self._follow_pending = True
            return Reply(mav2.MAV_RESULT_ACCEPTED, 0, "tracking; follow starts at lock-on")
        return Reply(mav2.MAV_RESULT_ACCEPTED)

    def _links_snapshot(self) -> list[_Link]:
        with self._lock:
            return list(self._links)

    def _follow_when_locked(self, links: list[_Link], timeout_s: float = 3.0) -> None:
        deadline = self._clock() + timeout_s
        problem = "no lock-on within 3 s"
        while self._clock() < deadline and not self._stop.is_set():
            state = self._control.status().state
            if state in ("FOLLOWING", "LOST"):
                return
            if state == "TRACKING":
                try:
                    self._control.start_follow()
                    log.info("camera component: follow started after the ground station's selection")
                    return
                except Exception as exc:  # noqa: BLE001 - tell the pilot why follow did not start
                    # the pipeline's refusals already read "Follow refused: ..." (one text for every door)
                    problem = str(exc) if str(exc).startswith("Follow refused") else f"Follow refused: {exc}"
                    break
            self._stop.wait(0.02)
        log.warning("camera component: %s", problem)
        for link in links:
            with self._lock:
                link.encoder.statustext_send(mav2.MAV_SEVERITY_WARNING, problem[:50].encode("ascii", "replace"))

    def _stop_tracking(self) -> Reply:
        try:
            self._control.clear_target()
        except Exception as exc:  # noqa: BLE001
            return Reply(mav2.MAV_RESULT_FAILED, 0, f"stop tracking: {exc}")
        with self._lock:
            self._mode = mav2.CAMERA_TRACKING_MODE_NONE
            self._point_radius_norm = NAN
        log.info("camera component: tracking stopped by the ground station")
        return Reply(mav2.MAV_RESULT_ACCEPTED)

    def _request_message(self, message_id: float) -> tuple[Reply, Callable[[_Link], None] | None]:
        mid = as_int(message_id)
        senders: dict[int, Callable[[_Link], None]] = {
            CAMERA_INFORMATION_ID: self._send_camera_information,
            TRACKING_STATUS_ID: self._send_tracking_status,
            HEARTBEAT_ID: self._send_heartbeat,
            CAMERA_SETTINGS_ID: self._send_camera_settings,
            CAMERA_CAPTURE_STATUS_ID: self._send_capture_status,
        }
        if self._video_stream is not None:
            senders[VIDEO_STREAM_INFORMATION_ID] = self._send_video_stream_information
        if mid is None or mid not in senders:
            return Reply(mav2.MAV_RESULT_DENIED, 1, f"request message: {message_id:.6g} not provided"), None
        return Reply(mav2.MAV_RESULT_ACCEPTED), senders[mid]

    def _set_message_interval(self, message_id: float, interval_us: float) -> Reply:
        reply, new_interval = check_message_interval(message_id, interval_us, TRACKING_STATUS_ID,
                                                     self._cfg.tracking_status_hz, self._cfg.max_tracking_status_hz)
        if reply.result != mav2.MAV_RESULT_ACCEPTED:
            return reply
        self._status_interval_s = new_interval
        self._wake.set()
        log.info("camera component: tracking status interval now %s", new_interval)
        return reply

    # --- output -----------------------------------------------------------------------------------------------
    def _time_boot_ms(self) -> int:
        return int(max(0.0, self._clock() - self._boot_s) * 1000) & 0xFFFFFFFF

    def _send_heartbeat(self, link: _Link) -> None:
        with self._lock:
            send_heartbeat(link.encoder)

    def _send_camera_information(self, link: _Link) -> None:
        status = self._control.status()
        with self._lock:
            send_camera_information(link.encoder, self._time_boot_ms(), self._cfg.vendor_name,
                                    self._cfg.model_name, status, self._video_stream)

    def _send_camera_settings(self, link: _Link) -> None:
        with self._lock:
            send_camera_settings(link.encoder, self._time_boot_ms())

    def _send_capture_status(self, link: _Link) -> None:
        with self._lock:
            send_capture_status(link.encoder, self._time_boot_ms())

    def _send_video_stream_information(self, link: _Link) -> None:
        if self._video_stream is None:
            return
        with self._lock:
            send_video_stream_information(link.encoder, self._video_stream)

    def tracking_status_fields(self, status: OperatorStatus) -> dict[str, float | int]:
        """CAMERA_TRACKING_IMAGE_STATUS fields for a pipeline status (camera_messages.tracking_status_fields),
        with the selection mode kept up to date: forgotten without a target, RECTANGLE when selected elsewhere."""
        boxed = has_box(status)
        with self._lock:
            if not boxed and status.state in NO_TARGET_STATES:
                self._mode = mav2.CAMERA_TRACKING_MODE_NONE
                self._point_radius_norm = NAN
            if boxed and self._mode == mav2.CAMERA_TRACKING_MODE_NONE:
                self._mode = mav2.CAMERA_TRACKING_MODE_RECTANGLE  # selected elsewhere (web page, config)
            mode, radius = self._mode, self._point_radius_norm
        return tracking_status_fields(status, mode, radius)

    def _send_tracking_status(self, link: _Link) -> None:
        fields = self.tracking_status_fields(self._control.status())
        with self._lock:
            link.encoder.camera_tracking_image_status_send(camera_device_id=0, **fields)

    # --- state for the web page -------------------------------------------------------------------------------
    @property
    def status_interval_s(self) -> float | None:
        return self._status_interval_s

    def gcs_heartbeat_age_s(self) -> float | None:
        """Seconds since the last heartbeat from an allowed ground station on any link (None: never)."""
        with self._lock:
            seen = [lk.last_gcs_heartbeat_s for lk in self._links if lk.last_gcs_heartbeat_s is not None]
        return (self._clock() - max(seen)) if seen else None
