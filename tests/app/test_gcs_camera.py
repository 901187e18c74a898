"""The MAVLink camera component against a pymavlink ground-station client over loopback UDP, with a fake
pipeline: advertising, track rectangle / point, stop, refusals with reasons, foreign system ids, signing, rates."""
from __future__ import annotations

import math
import time

import pytest
from pymavlink.dialects.v20 import common as m

from app.gcs.camera_component import CameraComponent, point_to_box_norm
from app.gcs.client import GcsClient
from app.gcs.config import GcsError, MavlinkConfig, SigningConfig
from app.gcs.transport import open_transport
from tests.app.gcs_fakes import FakeControl

KEY = bytes(range(32))


def _start(control: FakeControl, **cfg: object) -> CameraComponent:
    config = MavlinkConfig(gcs_url="udpin:127.0.0.1:0", **cfg)
    component = CameraComponent(control, config)
    component.add_transport(open_transport(config.gcs_url))
    component.start()
    return component


@pytest.fixture
def rig():
    control = FakeControl()
    component = _start(control)
    client = GcsClient(component._links[0].transport.local_address)
    client.heartbeat()
    yield control, component, client
    client.close()
    component.stop()


def _statuses(client: GcsClient, seconds: float) -> list:
    end = time.monotonic() + seconds
    out = []
    while time.monotonic() < end:
        out += [x for x in client.poll(0.05) if x.get_type() == "CAMERA_TRACKING_IMAGE_STATUS"]
    return out


def test_heartbeat_and_camera_information_advertise_tracking(rig) -> None:
    _, _, client = rig
    hb = client.wait_for(lambda x: x.get_type() == "HEARTBEAT", 3.0)
    assert hb is not None and hb.type == m.MAV_TYPE_CAMERA
    assert hb.get_srcSystem() == 1 and hb.get_srcComponent() == m.MAV_COMP_ID_CAMERA
    client.command(m.MAV_CMD_REQUEST_CAMERA_INFORMATION, 1)
    ack = client.wait_ack(m.MAV_CMD_REQUEST_CAMERA_INFORMATION)
    assert ack is not None and ack.result == m.MAV_RESULT_ACCEPTED
    info = client.wait_for(lambda x: x.get_type() == "CAMERA_INFORMATION", 3.0)
    assert info is not None
    assert info.flags & m.CAMERA_CAP_FLAGS_HAS_TRACKING_RECTANGLE
    assert info.flags & m.CAMERA_CAP_FLAGS_HAS_TRACKING_POINT
    assert (info.resolution_h, info.resolution_v) == (320, 180)
    client.command(m.MAV_CMD_REQUEST_MESSAGE, m.MAVLINK_MSG_ID_CAMERA_INFORMATION)
    assert client.wait_ack(m.MAV_CMD_REQUEST_MESSAGE).result == m.MAV_RESULT_ACCEPTED
    assert client.wait_for(lambda x: x.get_type() == "CAMERA_INFORMATION", 3.0) is not None


def test_qgroundcontrol_discovery_requests_are_answered(rig) -> None:
    _, _, client = rig
    for command, message in ((m.MAV_CMD_REQUEST_CAMERA_SETTINGS, "CAMERA_SETTINGS"),
                             (m.MAV_CMD_REQUEST_CAMERA_CAPTURE_STATUS, "CAMERA_CAPTURE_STATUS")):
        client.command(command, 1)
        assert client.wait_ack(command).result == m.MAV_RESULT_ACCEPTED
        assert client.wait_for(lambda x, name=message: x.get_type() == name, 3.0) is not None
    client.command(m.MAV_CMD_REQUEST_MESSAGE, m.MAVLINK_MSG_ID_STORAGE_INFORMATION)
    ack = client.wait_ack(m.MAV_CMD_REQUEST_MESSAGE)
    assert ack.result == m.MAV_RESULT_DENIED and ack.result_param2 == 1


def test_track_rectangle_selects_and_status_reports_the_box(rig) -> None:
    control, _, client = rig
    client.track_rectangle(0.25, 0.5, 0.5, 0.75)
    ack = client.wait_ack(m.MAV_CMD_CAMERA_TRACK_RECTANGLE)
    assert ack.result == m.MAV_RESULT_ACCEPTED
    assert control.calls[0] == ("select_target", (0.25, 0.5, 0.25, 0.25))
    status = client.wait_for(lambda x: x.get_type() == "CAMERA_TRACKING_IMAGE_STATUS"
                             and x.tracking_status == m.CAMERA_TRACKING_STATUS_FLAGS_ACTIVE, 3.0)
    assert status.tracking_mode == m.CAMERA_TRACKING_MODE_RECTANGLE
    assert status.rec_top_x == pytest.approx(0.25) and status.rec_bottom_y == pytest.approx(0.75)
    assert status.point_x == pytest.approx(0.375) and math.isnan(status.radius)
    control.move_box((0.5, 0.25, 0.25, 0.25))  # the tracker follows the target: the status follows it
    moved = client.wait_for(lambda x: x.get_type() == "CAMERA_TRACKING_IMAGE_STATUS"
                            and abs(x.rec_top_x - 0.5) < 1e-6, 3.0)
    assert moved is not None and moved.rec_top_y == pytest.approx(0.25)
    client.stop_tracking()
    assert client.wait_ack(m.MAV_CMD_CAMERA_STOP_TRACKING).result == m.MAV_RESULT_ACCEPTED
    assert control.calls[-1] == ("clear_target",)
    idle = client.wait_for(lambda x: x.get_type() == "CAMERA_TRACKING_IMAGE_STATUS"
                           and x.tracking_status == m.CAMERA_TRACKING_STATUS_FLAGS_IDLE, 3.0)
    assert idle is not None and idle.tracking_mode == m.CAMERA_TRACKING_MODE_NONE and math.isnan(idle.rec_top_x)


def test_track_point_expands_to_a_box(rig) -> None:
    control, _, client = rig
    client.track_point(0.5, 0.5, 0.1)
    ack = client.wait_ack(m.MAV_CMD_CAMERA_TRACK_POINT)
    assert ack.result == m.MAV_RESULT_ACCEPTED
    name, box = control.calls[-1]
    # radius 0.1 of the width (32 px) around the centre of a 320x180 frame -> 64x64 px
    assert name == "select_target"
    assert box == pytest.approx((0.4, (90 - 32) / 180, 0.2, 64 / 180))
    status = client.wait_for(lambda x: x.get_type() == "CAMERA_TRACKING_IMAGE_STATUS"
                             and x.tracking_mode == m.CAMERA_TRACKING_MODE_POINT, 3.0)
    assert status.radius == pytest.approx(0.1)


@pytest.mark.parametrize(
    ("params", "bad_param"),
    [
        ((math.nan, 0.1, 0.5, 0.5), 1),
        ((0.1, math.inf, 0.5, 0.5), 2),
        ((0.1, 0.1, 1.5, 0.5), 3),
        ((0.1, 0.1, 0.5, -0.2), 4),
        ((0.5, 0.1, 0.4, 0.5), 3),  # right edge left of the left edge
        ((0.1, 0.5, 0.5, 0.4), 4),
        ((0.5, 0.5, 0.505, 0.6), 3),  # under min_box_px (1.6 px wide)
    ],
)
def test_bad_rectangles_are_denied_with_the_parameter_and_never_applied(rig, params, bad_param) -> None:
    control, _, client = rig
    client.track_rectangle(*params)
    ack = client.wait_ack(m.MAV_CMD_CAMERA_TRACK_RECTANGLE)
    assert ack.result == m.MAV_RESULT_DENIED and ack.result_param2 == bad_param
    text = client.wait_for(lambda x: x.get_type() == "STATUSTEXT", 2.0)
    assert text is not None and "track rect" in text.text
    assert control.calls == []


def test_bad_point_radius_is_denied(rig) -> None:
    control, _, client = rig
    client.track_point(0.5, 0.5, math.nan)
    ack = client.wait_ack(m.MAV_CMD_CAMERA_TRACK_POINT)
    assert ack.result == m.MAV_RESULT_DENIED and ack.result_param2 == 3
    assert control.calls == []


def test_pipeline_refusal_is_reported_as_failed(rig) -> None:
    control, _, client = rig
    control.fail_select = RuntimeError("no frame yet")
    client.track_rectangle(0.1, 0.1, 0.4, 0.4)
    ack = client.wait_ack(m.MAV_CMD_CAMERA_TRACK_RECTANGLE)
    assert ack.result == m.MAV_RESULT_FAILED
    text = client.wait_for(lambda x: x.get_type() == "STATUSTEXT", 2.0)
    assert "no frame yet" in text.text


def test_commands_from_a_foreign_system_id_are_ignored(rig) -> None:
    control, component, _ = rig
    stranger = GcsClient(component._links[0].transport.local_address, system_id=42)
    try:
        stranger.track_rectangle(0.1, 0.1, 0.4, 0.4)
        assert stranger.wait_ack(m.MAV_CMD_CAMERA_TRACK_RECTANGLE, timeout_s=0.7) is None
    finally:
        stranger.close()
    assert control.calls == []
    assert component.counters.refused_system_id == 1


def test_commands_for_another_camera_or_system_get_no_answer(rig) -> None:
    control, _, client = rig
    client.track_rectangle(0.1, 0.1, 0.4, 0.4, target_system=7)
    client.command(m.MAV_CMD_CAMERA_TRACK_RECTANGLE, 0.1, 0.1, 0.4, 0.4, 101)  # camera id 101 is not us
    assert client.wait_ack(m.MAV_CMD_CAMERA_TRACK_RECTANGLE, timeout_s=0.7) is None
    assert control.calls == []


def test_unknown_command_targeted_at_us_is_unsupported(rig) -> None:
    _, _, client = rig
    client.command(m.MAV_CMD_IMAGE_START_CAPTURE, 0, 1, 1)
    assert client.wait_ack(m.MAV_CMD_IMAGE_START_CAPTURE).result == m.MAV_RESULT_UNSUPPORTED


def test_set_message_interval_changes_the_status_rate(rig) -> None:
    _, component, client = rig
    default = len(_statuses(client, 1.0))
    assert 10 <= default <= 26, default  # 20 Hz, generous for a loaded machine
    client.command(m.MAV_CMD_SET_MESSAGE_INTERVAL, m.MAVLINK_MSG_ID_CAMERA_TRACKING_IMAGE_STATUS, 200_000)
    assert client.wait_ack(m.MAV_CMD_SET_MESSAGE_INTERVAL).result == m.MAV_RESULT_ACCEPTED
    assert component.status_interval_s == pytest.approx(0.2)
    slow = len(_statuses(client, 1.0))
    assert 2 <= slow <= 7, slow
    client.command(m.MAV_CMD_SET_MESSAGE_INTERVAL, m.MAVLINK_MSG_ID_CAMERA_TRACKING_IMAGE_STATUS, -1)
    assert client.wait_ack(m.MAV_CMD_SET_MESSAGE_INTERVAL).result == m.MAV_RESULT_ACCEPTED
    _statuses(client, 0.2)
    assert _statuses(client, 0.6) == []
    for bad in (math.nan, -5, 1000):  # non-finite, negative, 1 kHz
        client.command(m.MAV_CMD_SET_MESSAGE_INTERVAL, m.MAVLINK_MSG_ID_CAMERA_TRACKING_IMAGE_STATUS, bad)
        ack = client.wait_ack(m.MAV_CMD_SET_MESSAGE_INTERVAL)
        assert ack.result == m.MAV_RESULT_DENIED and ack.result_param2 == 2
    assert component.status_interval_s is None


def test_follow_on_track_starts_follow() -> None:
    control = FakeControl()
    component = _start(control, follow_on_track=True)
    client = GcsClient(component._links[0].transport.local_address)
    try:
        client.track_rectangle(0.1, 0.1, 0.4, 0.4)
        assert client.wait_ack(m.MAV_CMD_CAMERA_TRACK_RECTANGLE).result == m.MAV_RESULT_ACCEPTED
        deadline = time.monotonic() + 5.0  # follow engages once the pipeline has locked on (asynchronous)
        while control.status().state != "FOLLOWING" and time.monotonic() < deadline:
            time.sleep(0.02)
        assert control.status().state == "FOLLOWING"
        assert control.calls[-1] == ("start_follow",)
    finally:
        client.close()
        component.stop()


def test_follow_on_track_reports_a_refused_follow() -> None:
    control = FakeControl()
    control.start_follow = lambda: (_ for _ in ()).throw(RuntimeError("link lost"))  # type: ignore[method-assign]
    component = _start(control, follow_on_track=True)
    client = GcsClient(component._links[0].transport.local_address)
    try:
        client.heartbeat()
        client.track_rectangle(0.1, 0.1, 0.4, 0.4)
        assert client.wait_ack(m.MAV_CMD_CAMERA_TRACK_RECTANGLE).result == m.MAV_RESULT_ACCEPTED
        text = client.wait_for(lambda x: x.get_type() == "STATUSTEXT" and "follow refused" in x.text.lower(), 5.0)
        assert text is not None and "link lost" in text.text
        assert control.status().state == "TRACKING"
    finally:
        client.close()
        component.stop()


def test_signing_refuses_unsigned_and_accepts_signed(tmp_path) -> None:
    key_file = tmp_path / "mavlink.key"
    key_file.write_bytes(KEY.hex().encode() + b"\n")
    control = FakeControl()
    component = _start(control, signing=SigningConfig(key_file=key_file))
    address = component._links[0].transport.local_address
    unsigned, wrong, signed = GcsClient(address), GcsClient(address, key=bytes(32)), GcsClient(address, key=KEY)
    try:
        unsigned.track_rectangle(0.1, 0.1, 0.4, 0.4)
        wrong.track_rectangle(0.1, 0.1, 0.4, 0.4)
        assert unsigned.wait_ack(m.MAV_CMD_CAMERA_TRACK_RECTANGLE, timeout_s=0.7) is None
        assert wrong.wait_ack(m.MAV_CMD_CAMERA_TRACK_RECTANGLE, timeout_s=0.3) is None
        assert control.calls == [] and component.counters.refused_unsigned == 2
        signed.track_rectangle(0.1, 0.1, 0.4, 0.4)
        ack = signed.wait_ack(m.MAV_CMD_CAMERA_TRACK_RECTANGLE)
        assert ack is not None and ack.result == m.MAV_RESULT_ACCEPTED and ack.get_signed()
        assert control.calls == [("select_target", pytest.approx((0.1, 0.1, 0.3, 0.3)))]
    finally:
        for client in (unsigned, wrong, signed):
            client.close()
        component.stop()


def test_missing_key_file_is_a_clear_error(tmp_path) -> None:
    with pytest.raises(GcsError, match="signing key file"):
        CameraComponent(FakeControl(), MavlinkConfig(signing=SigningConfig(key_file=tmp_path / "nope.key")))


def test_vehicle_link_hook_serves_the_component() -> None:
    """On the vehicle link: messages come through mavutil-style message_hooks, replies go out through write()."""

    class FakeMavutil:
        def __init__(self) -> None:
            self.message_hooks: list = []
            self.written: list[bytes] = []

        def write(self, data: bytes) -> None:
            self.written.append(data)

    control, conn = FakeControl(), FakeMavutil()
    component = CameraComponent(control, MavlinkConfig(gcs_url=None))
    component.attach_vehicle_connection(conn)
    component.start()
    try:
        gcs = m.MAVLink(None, srcSystem=255, srcComponent=190)
        msg = m.MAVLink_command_long_message(1, 100, m.MAV_CMD_CAMERA_TRACK_RECTANGLE, 0, 0.2, 0.2, 0.6, 0.6, 0, 0, 0)
        decoded = gcs.decode(bytearray(msg.pack(gcs)))
        for hook in conn.message_hooks:
            hook(conn, decoded)
        reader = m.MAVLink(None)
        deadline = time.monotonic() + 3.0
        acks = []
        while time.monotonic() < deadline and not acks:
            time.sleep(0.02)
            for data in list(conn.written):
                acks += [x for x in reader.parse_buffer(data) or [] if x.get_type() == "COMMAND_ACK"]
            conn.written.clear()
        assert acks and acks[0].result == m.MAV_RESULT_ACCEPTED and acks[0].get_srcComponent() == 100
        assert control.status().state == "TRACKING"
    finally:
        component.stop()
    assert conn.message_hooks == []


@pytest.mark.parametrize(
    ("state", "box", "flags", "mode"),
    [
        ("AWAITING_TARGET", None, m.CAMERA_TRACKING_STATUS_FLAGS_IDLE, m.CAMERA_TRACKING_MODE_NONE),
        ("TRACKING", (0.1, 0.2, 0.3, 0.4), m.CAMERA_TRACKING_STATUS_FLAGS_ACTIVE, m.CAMERA_TRACKING_MODE_RECTANGLE),
        ("FOLLOWING", (0.1, 0.2, 0.3, 0.4), m.CAMERA_TRACKING_STATUS_FLAGS_ACTIVE, m.CAMERA_TRACKING_MODE_RECTANGLE),
        ("HOLDING", (0.1, 0.2, 0.3, 0.4), m.CAMERA_TRACKING_STATUS_FLAGS_ACTIVE, m.CAMERA_TRACKING_MODE_RECTANGLE),
        ("LOST", None, m.CAMERA_TRACKING_STATUS_FLAGS_ACTIVE | m.CAMERA_TRACKING_STATUS_FLAGS_COASTING,
         m.CAMERA_TRACKING_MODE_RECTANGLE),
        ("LOST", (0.1, 0.2, 0.3, 0.4), m.CAMERA_TRACKING_STATUS_FLAGS_ACTIVE | m.CAMERA_TRACKING_STATUS_FLAGS_COASTING,
         m.CAMERA_TRACKING_MODE_RECTANGLE),
        ("TRACKING", (math.nan, 0.2, 0.3, 0.4), m.CAMERA_TRACKING_STATUS_FLAGS_IDLE, m.CAMERA_TRACKING_MODE_NONE),
    ],
)
def test_tracking_status_fields_per_state(state, box, flags, mode) -> None:
    from app.operator import OperatorStatus

    component = CameraComponent(FakeControl(), MavlinkConfig(gcs_url=None))
    component.tracking_status_fields(OperatorStatus(state="TRACKING", box_norm=(0.5, 0.5, 0.1, 0.1)))  # selected
    fields = component.tracking_status_fields(OperatorStatus(state=state, box_norm=box))
    assert fields["tracking_status"] == flags and fields["tracking_mode"] == mode
    if box is not None and math.isfinite(box[0]):
        assert fields["rec_top_x"] == pytest.approx(0.1) and fields["rec_bottom_y"] == pytest.approx(0.6)
        assert fields["point_x"] == pytest.approx(0.25)
    else:
        assert math.isnan(fields["rec_top_x"])


@pytest.mark.parametrize(
    ("x", "y", "r", "expected"),
    [
        (0.5, 0.5, 0.05, (0.45, 0.5 - 16 / 180, 0.1, 32 / 180)),
        (0.0, 0.0, 0.05, (0.0, 0.0, 16 / 320, 16 / 180)),  # clipped at the corner
        (1.0, 1.0, 0.0, (1 - 4 / 320, 1 - 4 / 180, 4 / 320, 4 / 180)),  # radius 0: the minimum box, inside
    ],
)
def test_point_to_box_norm(x, y, r, expected) -> None:
    assert point_to_box_norm(x, y, r, 320, 180, 4) == pytest.approx(expected)


def test_client_command_line(rig, capsys) -> None:
    from app.gcs.client import main

    control, component, _ = rig
    host, port = component._links[0].transport.local_address
    assert main([f"{host}:{port}", "track", "0.1", "0.1", "0.4", "0.4"]) == 0
    assert "MAV_RESULT_ACCEPTED" in capsys.readouterr().out
    assert control.status().state == "TRACKING"
    assert main([f"{host}:{port}", "track", "0.5", "0.1", "0.4", "0.4"]) == 1
    out = capsys.readouterr().out
    assert "MAV_RESULT_DENIED (result_param2=3)" in out
