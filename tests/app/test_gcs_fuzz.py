"""Hostile input: random, truncated and mutated MAVLink frames for a bounded time never crash or stall the camera
component; it keeps streaming and still answers a good command afterwards."""
from __future__ import annotations

import random
import time

from pymavlink.dialects.v20 import common as m

from app.gcs.camera_component import CameraComponent
from app.gcs.client import GcsClient
from app.gcs.config import MavlinkConfig
from app.gcs.transport import open_transport
from tests.app.gcs_fakes import FakeControl

FUZZ_SECONDS = 2.0


def _valid_frames(rng: random.Random) -> list[bytes]:
    enc = m.MAVLink(None, srcSystem=255, srcComponent=190)
    msgs = [
        m.MAVLink_command_long_message(1, 100, m.MAV_CMD_CAMERA_TRACK_RECTANGLE, 0, *(rng.uniform(-2, 2) for _ in range(7))),
        m.MAVLink_command_long_message(1, 100, m.MAV_CMD_CAMERA_TRACK_POINT, 0, float("nan"), float("inf"), -1e30, 0, 0, 0, 0),
        m.MAVLink_command_long_message(0, 0, m.MAV_CMD_SET_MESSAGE_INTERVAL, 0, 275, rng.uniform(-1e9, 1e9), 0, 0, 0, 0, 0),
        m.MAVLink_command_long_message(1, 100, m.MAV_CMD_REQUEST_MESSAGE, 0, rng.randrange(0, 70000), 0, 0, 0, 0, 0, 0),
        m.MAVLink_command_int_message(1, 100, 0, m.MAV_CMD_CAMERA_TRACK_RECTANGLE, 0, 0, 1, 2, 3, 4, 5, 6, 7),
        m.MAVLink_heartbeat_message(6, 8, 0, 0, 4, 3),
    ]
    return [bytes(x.pack(enc)) for x in msgs]


def test_fuzzed_frames_never_crash_or_stall(caplog) -> None:
    rng = random.Random(1234)
    control = FakeControl()
    component = CameraComponent(control, MavlinkConfig(gcs_url="udpin:127.0.0.1:0", tracking_status_hz=20.0))
    component.add_transport(open_transport("udpin:127.0.0.1:0"))
    component.start()
    address = component._links[0].transport.local_address
    attacker = GcsClient(address)
    sent = 0
    try:
        deadline = time.monotonic() + FUZZ_SECONDS
        while time.monotonic() < deadline:
            frame = rng.choice(_valid_frames(rng))
            kind = rng.randrange(4)
            if kind == 0:
                data = bytes(rng.randrange(256) for _ in range(rng.randrange(1, 300)))
            elif kind == 1:
                data = frame[: rng.randrange(1, len(frame))]  # truncated
            elif kind == 2:
                mutated = bytearray(frame)
                for _ in range(rng.randrange(1, 4)):
                    mutated[rng.randrange(len(mutated))] = rng.randrange(256)
                data = bytes(mutated)
            else:
                data = frame
            attacker.send_raw(data)
            sent += 1
            if sent % 50 == 0:
                attacker.poll(0.0)  # drain replies so our socket buffer does not fill
        # the component still lives: threads up, status stream flowing, a good command answered promptly
        assert all(t.is_alive() for t in component._threads)
        observer = GcsClient(address, component_id=191)  # not the fuzzer's ids: its acks are not ours
        try:
            observer.heartbeat()
            t0 = time.monotonic()
            # the flood may still fill the component's socket buffer, where the kernel drops datagrams: retry as
            # the MAVLink command protocol does (a GCS re-sends an unanswered command)
            ack = None
            for _ in range(3):
                observer.track_rectangle(0.1, 0.1, 0.3, 0.3)
                ack = observer.wait_ack(m.MAV_CMD_CAMERA_TRACK_RECTANGLE, timeout_s=1.5)
                if ack is not None:
                    break
            assert ack is not None and ack.result == m.MAV_RESULT_ACCEPTED
            assert time.monotonic() - t0 < 5.0
            # the fuzzer may have switched the stream off with a valid -1 interval: ask for 20 Hz again
            observer.command(m.MAV_CMD_SET_MESSAGE_INTERVAL, 275, 50_000)
            assert observer.wait_ack(m.MAV_CMD_SET_MESSAGE_INTERVAL).result == m.MAV_RESULT_ACCEPTED
            assert observer.wait_for(lambda x: x.get_type() == "CAMERA_TRACKING_IMAGE_STATUS", 3.0) is not None
        finally:
            observer.close()
    finally:
        attacker.close()
        component.stop()
    assert sent > 100
    assert component.counters.handler_errors == 0, "a message made a handler raise"
    assert not any(r.levelname == "ERROR" for r in caplog.records)


def test_parser_survives_every_truncation_of_every_frame() -> None:
    control = FakeControl()
    component = CameraComponent(control, MavlinkConfig(gcs_url=None))
    from app.gcs.camera_component import _Link, _Writer

    replies: list[bytes] = []
    link = _Link(name="test", encoder=m.MAVLink(_Writer(replies.append)))
    for frame in _valid_frames(random.Random(7)):
        for cut in range(len(frame)):
            component.handle_bytes(link, "peer", frame[:cut])
            component.handle_bytes(link, "peer", frame[cut:])
    assert component.counters.handler_errors == 0
    assert replies, "the intact halves were still understood and answered"


def test_a_truncated_udp_datagram_cannot_swallow_the_next_command() -> None:
    control = FakeControl()
    component = CameraComponent(control, MavlinkConfig(gcs_url="udpin:127.0.0.1:0"))
    component.add_transport(open_transport("udpin:127.0.0.1:0"))
    component.start()
    client = GcsClient(component._links[0].transport.local_address)
    try:
        enc = m.MAVLink(None, srcSystem=255, srcComponent=190)
        frame = bytes(m.MAVLink_command_long_message(1, 100, m.MAV_CMD_CAMERA_TRACK_RECTANGLE, 0,
                                                     0.1, 0.1, 0.3, 0.3, 0, 0, 0).pack(enc))
        client.send_raw(b"\xfd\xff" + frame[2:10])  # a header announcing 255 bytes, then nothing
        client.track_rectangle(0.1, 0.1, 0.3, 0.3)
        ack = client.wait_ack(m.MAV_CMD_CAMERA_TRACK_RECTANGLE, timeout_s=3.0)
        assert ack is not None and ack.result == m.MAV_RESULT_ACCEPTED
        assert component.counters.bad_packets >= 1
    finally:
        client.close()
        component.stop()
