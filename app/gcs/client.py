"""A minimal pymavlink ground station for the camera component: select / stop tracking, change the status rate,
read CAMERA_TRACKING_IMAGE_STATUS. The tests use it, and it helps to try a vehicle without QGroundControl.

It speaks MAVLink 2 over UDP (its own socket on 127.0.0.1 by default), optionally signed.
"""
from __future__ import annotations

import logging
import socket
import time
from collections.abc import Callable

from pymavlink.dialects.v20 import common as mav2

from app.gcs.signing import apply_signing, load_signing_key

log = logging.getLogger(__name__)


class GcsClient:
    """Sends to `target` (host, port) from its own UDP socket; replies come back to that socket."""

    def __init__(
        self,
        target: tuple[str, int] | None = None,
        system_id: int = 255,
        component_id: int = mav2.MAV_COMP_ID_MISSIONPLANNER,
        key: bytes | None = None,
        bind: tuple[str, int] = ("127.0.0.1", 0),
    ) -> None:
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(bind)
        self.target = target
        self.mav = mav2.MAVLink(self, srcSystem=system_id, srcComponent=component_id)
        self.mav.robust_parsing = True
        if key is not None:
            apply_signing(self.mav, key)

    @property
    def address(self) -> tuple[str, int]:
        return self.sock.getsockname()[:2]

    def write(self, data: bytes) -> None:  # the pymavlink encoder's file
        if self.target is not None:
            self.sock.sendto(bytes(data), self.target)

    def send_raw(self, data: bytes) -> None:
        if self.target is not None:
            self.sock.sendto(bytes(data), self.target)

    def close(self) -> None:
        self.sock.close()

    def heartbeat(self) -> None:
        self.mav.heartbeat_send(mav2.MAV_TYPE_GCS, mav2.MAV_AUTOPILOT_INVALID, 0, 0, mav2.MAV_STATE_ACTIVE)

    def command(self, command: int, *params: float, target_system: int = 1,
                target_component: int = mav2.MAV_COMP_ID_CAMERA) -> None:
        values = list(params) + [0.0] * (7 - len(params))
        self.mav.command_long_send(target_system, target_component, command, 0, *values[:7])

    def poll(self, timeout_s: float) -> list:
        """Messages that arrive within `timeout_s` (at least one recv attempt)."""
        self.sock.settimeout(max(0.001, timeout_s))
        out = []
        try:
            data, addr = self.sock.recvfrom(65535)
        except (TimeoutError, BlockingIOError):
            return out
        if self.target is None:
            self.target = addr  # a udpout component: answer where it sends from
        out.extend(m for m in (self.mav.parse_buffer(data) or []) if m.get_type() != "BAD_DATA")
        return out

    def wait_for(self, predicate: Callable[[object], bool], timeout_s: float) -> object | None:
        """The first message for which predicate(msg) holds, or None after timeout_s."""
        deadline = time.monotonic() + timeout_s
        while (left := deadline - time.monotonic()) > 0:
            for msg in self.poll(min(left, 0.2)):
                if predicate(msg):
                    return msg
        return None

    def wait_ack(self, command: int, timeout_s: float = 3.0) -> object | None:
        """The COMMAND_ACK for `command` addressed to this client (acks reach every peer of a UDP link)."""
        me = (self.mav.srcSystem, self.mav.srcComponent)

        def mine(m: object) -> bool:
            return (m.get_type() == "COMMAND_ACK" and m.command == command  # type: ignore[attr-defined]
                    and m.target_system in (0, me[0]) and m.target_component in (0, me[1]))  # type: ignore

        return self.wait_for(mine, timeout_s)

    def track_rectangle(self, x1: float, y1: float, x2: float, y2: float, **kw: int) -> None:
        self.command(mav2.MAV_CMD_CAMERA_TRACK_RECTANGLE, x1, y1, x2, y2, 0.0, **kw)

    def track_point(self, x: float, y: float, radius: float, **kw: int) -> None:
        self.command(mav2.MAV_CMD_CAMERA_TRACK_POINT, x, y, radius, 0.0, **kw)

    def stop_tracking(self, **kw: int) -> None:
        self.command(mav2.MAV_CMD_CAMERA_STOP_TRACKING, 0.0, **kw)


def main(argv: list[str] | None = None) -> int:
    """`python -m app.gcs.client HOST:PORT track X1 Y1 X2 Y2 | point X Y R | stop | watch [SECONDS]`."""
    import argparse

    from pymavlink.dialects.v20 import common as m

    parser = argparse.ArgumentParser(prog="python -m app.gcs.client",
                                     description="Send camera-tracking commands to a followme camera component.")
    parser.add_argument("target", help="HOST:PORT of the component's udpin link")
    parser.add_argument("action", choices=["track", "point", "stop", "watch"])
    parser.add_argument("values", nargs="*", type=float)
    parser.add_argument("--system-id", type=int, default=255)
    parser.add_argument("--camera-system-id", type=int, default=1)
    parser.add_argument("--key-file", default=None, help="MAVLink signing key file")
    args = parser.parse_args(argv)
    host, _, port = args.target.rpartition(":")
    key = None
    if args.key_file:
        key = load_signing_key(args.key_file)
    client = GcsClient((host, int(port)), system_id=args.system_id, key=key)
    need = {"track": 4, "point": 3, "stop": 0, "watch": None}[args.action]
    if need is not None and len(args.values) != need:
        parser.error(f"{args.action} takes {need} numbers")
    try:
        client.heartbeat()
        kw = {"target_system": args.camera_system_id}
        if args.action == "watch":
            end = time.monotonic() + (args.values[0] if args.values else 5.0)
            while time.monotonic() < end:
                for msg in client.poll(0.2):
                    if msg.get_type() in ("CAMERA_TRACKING_IMAGE_STATUS", "STATUSTEXT", "HEARTBEAT"):
                        print(msg)
            return 0
        if args.action == "track":
            client.track_rectangle(*args.values, **kw)
            command = m.MAV_CMD_CAMERA_TRACK_RECTANGLE
        elif args.action == "point":
            client.track_point(*args.values, **kw)
            command = m.MAV_CMD_CAMERA_TRACK_POINT
        else:
            client.stop_tracking(**kw)
            command = m.MAV_CMD_CAMERA_STOP_TRACKING
        ack = client.wait_ack(command, 3.0)
        if ack is None:
            print("no answer (wrong address, system id not allowed, or signing required)")
            return 1
        result = m.enums["MAV_RESULT"][ack.result].name
        print(f"{result} (result_param2={ack.result_param2})")
        text = client.wait_for(lambda x: x.get_type() == "STATUSTEXT", 0.3)
        if text is not None:
            print(text.text)
        return 0 if ack.result == m.MAV_RESULT_ACCEPTED else 1
    finally:
        client.close()


if __name__ == "__main__":  # pragma: no cover
    raise SystemExit(main())
