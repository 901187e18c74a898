"""Ground-station figures on this machine: command round trip (TRACK_RECTANGLE -> COMMAND_ACK) over loopback UDP,
the CAMERA_TRACKING_IMAGE_STATUS rate achieved, MJPEG encode time, and hostile-input throughput; then, through the
ground station as the application starts it, as threads and in its own process (the default, app/gcs/process.py,
where the selection crosses a pipe to the pipeline): TRACK_RECTANGLE -> ACK again, and the web page's Abort
(POST /api/abort -> the pipeline's abort() -> the answer).

Run: `followme bench gcs [--json]` (a stand-in pipeline; nothing is flown).
"""
from __future__ import annotations

import argparse
import http.client
import json
import logging
import random
import socket
import statistics
import threading
import time
from dataclasses import replace

import numpy as np
from pymavlink.dialects.v20 import common as mav2

from app.gcs import GcsConfig, start_ground_station
from app.gcs.camera_component import CameraComponent
from app.gcs.client import GcsClient
from app.gcs.config import MavlinkConfig
from app.gcs.mjpeg import MjpegEncoder
from app.gcs.transport import open_transport
from app.operator import OperatorStatus


class _StandIn:
    """The smallest OperatorControl: accepts every selection at once."""

    def __init__(self, width_px: int, height_px: int) -> None:
        self._lock = threading.Lock()
        self._status = OperatorStatus(state="AWAITING_TARGET", frame_width_px=width_px, frame_height_px=height_px)
        rng = np.random.default_rng(0)
        self.frame = rng.integers(0, 255, (height_px, width_px, 3), dtype=np.uint8)
        self.aborts = 0

    def select_target(self, box_norm: tuple[float, float, float, float]) -> None:
        with self._lock:
            self._status = replace(self._status, state="TRACKING", box_norm=tuple(box_norm))

    def start_follow(self) -> None: ...
    def set_follow_mode(self, mode: str) -> None: ...
    def stop_follow(self) -> None: ...

    def abort(self) -> None:
        self.aborts += 1

    def clear_target(self) -> None:
        with self._lock:
            self._status = replace(self._status, state="AWAITING_TARGET", box_norm=None)

    def status(self) -> OperatorStatus:
        with self._lock:
            return self._status

    def latest_annotated_frame(self) -> np.ndarray:
        return self.frame

    def add_status_listener(self, callback: object) -> None: ...


def run(rounds: int = 50, width_px: int = 640, height_px: int = 360, status_s: float = 3.0,
        mjpeg_frames: int = 30) -> dict:
    control = _StandIn(width_px, height_px)
    component = CameraComponent(control, MavlinkConfig(gcs_url="udpin:127.0.0.1:0"))
    transport = open_transport("udpin:127.0.0.1:0")
    component.add_transport(transport)
    component.start()
    client = GcsClient(transport.local_address)
    out: dict = {}
    try:
        client.heartbeat()
        rtts = []
        for i in range(rounds):
            x = 0.1 + 0.5 * (i % 10) / 10
            time.sleep(0.02)  # a pilot's commands come one at a time: measure from an idle component
            t0 = time.perf_counter()
            client.track_rectangle(x, 0.2, x + 0.2, 0.5)
            if client.wait_ack(mav2.MAV_CMD_CAMERA_TRACK_RECTANGLE, 2.0) is not None:
                rtts.append((time.perf_counter() - t0) * 1000.0)
        out["track_rectangle_ack_ms_median"] = statistics.median(rtts)
        out["track_rectangle_ack_ms_p95"] = sorted(rtts)[int(0.95 * (len(rtts) - 1))]
        count, t0 = 0, time.monotonic()
        while time.monotonic() - t0 < status_s:
            count += sum(1 for x in client.poll(0.05) if x.get_type() == "CAMERA_TRACKING_IMAGE_STATUS")
        out["tracking_status_hz"] = count / (time.monotonic() - t0)
        rng = random.Random(1)
        junk = [bytes(rng.randrange(256) for _ in range(rng.randrange(10, 280))) for _ in range(500)]
        link = component._links[0]
        t0 = time.perf_counter()
        for data in junk:
            component.handle_bytes(link, "bench", data)
        out["garbage_datagrams_per_s"] = len(junk) / (time.perf_counter() - t0)
    finally:
        client.close()
        component.stop()
    encoder = MjpegEncoder(control.latest_annotated_frame, quality=80)
    times = []
    for _ in range(mjpeg_frames):
        control.frame = control.frame.copy()
        encoder.encode_once()
        times.append(encoder.encode_ms)
    out["mjpeg_encode_ms_median"] = statistics.median(times)
    out["mjpeg_frame_kib"] = len(encoder.latest()[1]) / 1024
    out["frame"] = f"{width_px}x{height_px} (random noise: the worst case for JPEG)"
    out.update(round_trips(control, rounds, process=False))
    out.update(round_trips(control, rounds, process=True))
    return out


def _median_p95(values: list[float], key: str) -> dict[str, float]:
    ordered = sorted(values)
    return {f"{key}_median": statistics.median(ordered), f"{key}_p95": ordered[int(0.95 * (len(ordered) - 1))]}


def round_trips(control: _StandIn, rounds: int, process: bool) -> dict[str, float]:
    """TRACK_RECTANGLE -> ACK and POST /api/abort round trips through start_ground_station, in the ground
    station's own process (keys `process_...`) or as threads of this one (keys `threads_...`)."""
    gcs = start_ground_station(control, GcsConfig.from_dict({"mavlink": {"gcs_url": "udpin:127.0.0.1:0"},
                                                             "web": {"port": 0}, "process": process}))
    prefix = "process" if process else "threads"
    client = GcsClient(gcs.mavlink_address)
    out: dict[str, float] = {}
    try:
        client.heartbeat()
        acks, aborts = [], []
        for i in range(rounds):
            x = 0.1 + 0.5 * (i % 10) / 10
            time.sleep(0.02)
            t0 = time.perf_counter()
            client.track_rectangle(x, 0.2, x + 0.2, 0.5)
            if client.wait_ack(mav2.MAV_CMD_CAMERA_TRACK_RECTANGLE, 2.0) is not None:
                acks.append((time.perf_counter() - t0) * 1000.0)
        conn = http.client.HTTPConnection("127.0.0.1", gcs.web_port, timeout=5)
        conn.connect()
        # http.client sends a request's headers and body in two writes: without this, Nagle's algorithm and
        # the server's delayed ACK add 40 ms that a browser's one-packet POST does not see
        conn.sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        for _ in range(rounds):
            time.sleep(0.02)
            before = control.aborts
            t0 = time.perf_counter()
            conn.request("POST", "/api/abort", body=b"{}", headers={"Content-Type": "application/json"})
            resp = conn.getresponse()
            resp.read()
            if resp.status == 200 and control.aborts == before + 1:
                aborts.append((time.perf_counter() - t0) * 1000.0)
        conn.close()
        if acks:
            out.update(_median_p95(acks, f"{prefix}_track_rectangle_ack_ms"))
        if aborts:
            out.update(_median_p95(aborts, f"{prefix}_web_abort_ms"))
    finally:
        client.close()
        gcs.stop()
    return out


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="followme bench gcs", description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--json", action="store_true", help="print the figures as JSON")
    parser.add_argument("--rounds", type=int, default=50, help="TRACK_RECTANGLE round trips (default 50)")
    parser.add_argument("--status-s", type=float, default=3.0,
                        help="seconds of tracking-status stream to count (default 3)")
    args = parser.parse_args(argv)
    if args.rounds < 1 or not args.status_s > 0:
        parser.error("--rounds must be >= 1 and --status-s > 0")
    logging.basicConfig(level=logging.WARNING)
    gcs_log = logging.getLogger("app.gcs")
    level = gcs_log.level
    gcs_log.setLevel(logging.WARNING)  # not one INFO line per benchmarked selection
    try:
        result = run(rounds=args.rounds, status_s=args.status_s)
    finally:
        gcs_log.setLevel(level)
    if args.json:
        print(json.dumps(result, indent=2))
    else:
        for key, value in result.items():
            print(f"{key:32s} {value:.2f}" if isinstance(value, float) else f"{key:32s} {value}")
    return 0


if __name__ == "__main__":  # pragma: no cover
    raise SystemExit(main())
