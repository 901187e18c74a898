"""The ground station in its own process (`gcs.process: true`, the default) against a fake pipeline in this one:
operator calls and their refusals cross the pipe, statuses and frames come down (frames through shared memory),
the child's logs reach this process, priorities, start failures, stop, and the child dying while following."""
from __future__ import annotations

import http.client
import json
import logging
import os
import signal
import time
from multiprocessing import shared_memory

import cv2
import numpy as np
import pytest
from pymavlink.dialects.v20 import common as m

from app.gcs import GcsConfig, GroundStationProcess, start_ground_station
from app.gcs.client import GcsClient
from app.gcs.process import OPERATOR_CALLS
from app.priority import WEB_NICE
from tests.app.gcs_fakes import FakeControl


def _cfg(**extra: object) -> GcsConfig:
    return GcsConfig.from_dict({"mavlink": {"gcs_url": "udpin:127.0.0.1:0"}, "web": {"port": 0}, **extra})


def _request(gcs: GroundStationProcess, method: str, path: str, body: object = None) -> tuple[int, object]:
    conn = http.client.HTTPConnection("127.0.0.1", gcs.web_port, timeout=5)
    headers = {"Content-Type": "application/json"} if body is not None else {}
    conn.request(method, path, body=json.dumps(body) if body is not None else None, headers=headers)
    resp = conn.getresponse()
    data = resp.read()
    conn.close()
    if resp.getheader("Content-Type", "").startswith("application/json"):
        return resp.status, json.loads(data)
    return resp.status, data


def _wait(predicate, timeout_s: float = 15.0, what: str = "") -> None:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if predicate():
            return
        time.sleep(0.02)
    raise AssertionError(f"not within {timeout_s:g} s: {what}")


def _snapshot_shape(gcs: GroundStationProcess) -> tuple[int, ...] | None:
    code, jpeg = _request(gcs, "GET", "/snapshot.jpg")
    return cv2.imdecode(np.frombuffer(jpeg, np.uint8), cv2.IMREAD_COLOR).shape if code == 200 else None


@pytest.fixture
def station():
    control = FakeControl()
    gcs = start_ground_station(control, _cfg())
    assert isinstance(gcs, GroundStationProcess)
    yield control, gcs
    gcs.stop()


def test_web_calls_cross_to_the_pipeline_and_refusals_come_back_typed(station) -> None:
    control, gcs = station
    code, data = _request(gcs, "POST", "/api/select", {"box_norm": [0.1, 0.2, 0.3, 0.4]})
    assert code == 200 and data["ok"], data
    assert control.calls[-1] == ("select_target", (0.1, 0.2, 0.3, 0.4))
    # the status the answer shows is the pipeline's, come down the pipe after the call
    _wait(lambda: _request(gcs, "GET", "/api/status")[1]["state"] == "TRACKING", what="TRACKING in the status")
    assert _request(gcs, "POST", "/api/follow", {})[0] == 200
    _wait(lambda: _request(gcs, "GET", "/api/status")[1]["state"] == "FOLLOWING", what="FOLLOWING")
    # OperatorRefused keeps its reason (400); another error of the pipeline is 409 with its message
    code, data = _request(gcs, "POST", "/api/mode", {"mode": "orbit"})
    assert code == 400 and "stop follow before switching" in data["error"].lower(), data
    assert _request(gcs, "POST", "/api/abort", {})[0] == 200
    _wait(lambda: _request(gcs, "GET", "/api/status")[1]["state"] == "HOLDING", what="HOLDING after abort")
    code, data = _request(gcs, "POST", "/api/follow", {})
    assert code == 409 and "cannot follow in state HOLDING" in data["error"], data
    assert [c[0] for c in control.calls] == ["select_target", "start_follow", "set_follow_mode", "abort",
                                             "start_follow"]
    assert gcs.counts["calls"] == 5 and gcs.counts["calls_failed"] == 2


def test_frames_come_through_shared_memory_once_per_change(station) -> None:
    control, gcs = station
    control.frame[:] = (10, 200, 30)
    control.new_frame()
    for cb in control._listeners:
        cb(control.status())
    _wait(lambda: _request(gcs, "GET", "/snapshot.jpg")[0] == 200, what="a snapshot")
    code, jpeg = _request(gcs, "GET", "/snapshot.jpg")
    assert code == 200
    image = cv2.imdecode(np.frombuffer(jpeg, np.uint8), cv2.IMREAD_COLOR)
    assert image.shape == control.frame.shape
    assert np.abs(image[50:60, 50:60].astype(int) - (10, 200, 30)).max() < 12  # BGR, through JPEG
    written = gcs.counts["frames"]
    time.sleep(0.5)  # nothing changed: nothing copied again
    assert gcs.counts["frames"] == written
    bigger = np.zeros((240, 400, 3), np.uint8)  # a new frame size: a new ring, the old one unlinked
    old_ring = gcs._ring.name
    control.frame = bigger
    _wait(lambda: gcs._ring is not None and gcs._ring.name != old_ring, what="a new ring")
    _wait(lambda: _snapshot_shape(gcs) == bigger.shape, what="the new size in the snapshot")
    with pytest.raises(FileNotFoundError):
        shared_memory.SharedMemory(name=old_ring)


def test_mavlink_commands_are_answered_in_the_child_and_selections_reach_the_pipeline(station) -> None:
    control, gcs = station
    client = GcsClient(gcs.mavlink_address)
    try:
        client.heartbeat()
        client.command(m.MAV_CMD_REQUEST_MESSAGE, m.MAVLINK_MSG_ID_CAMERA_INFORMATION, target_component=100)
        assert client.wait_for(lambda x: x.get_type() == "CAMERA_INFORMATION", 5.0) is not None
        client.track_rectangle(0.4, 0.4, 0.6, 0.6)
        ack = client.wait_ack(m.MAV_CMD_CAMERA_TRACK_RECTANGLE, timeout_s=5.0)
        assert ack is not None and ack.result == m.MAV_RESULT_ACCEPTED
        assert control.calls[-1][0] == "select_target"
        assert control.calls[-1][1] == pytest.approx((0.4, 0.4, 0.2, 0.2))
        status = client.wait_for(lambda x: x.get_type() == "CAMERA_TRACKING_IMAGE_STATUS"
                                 and x.tracking_status == m.CAMERA_TRACKING_STATUS_FLAGS_ACTIVE, 5.0)
        assert status is not None  # the pipeline's TRACKING status came down and went out to the GCS
    finally:
        client.close()


def test_the_childs_logs_reach_this_process(caplog) -> None:
    caplog.set_level(logging.INFO)
    gcs = start_ground_station(FakeControl(), _cfg())
    try:
        page = [r for r in caplog.records if r.name == "app.gcs.web" and "web operator page on" in r.getMessage()]
        assert page and page[0].processName == "followme-gcs"
    finally:
        gcs.stop()


def test_every_thread_of_the_child_runs_at_web_nice_not_twice_it(station) -> None:
    _, gcs = station
    pid = gcs._process.pid
    base = os.getpriority(os.PRIO_PROCESS, 0)
    nices = {tid: os.getpriority(os.PRIO_PROCESS, int(tid)) for tid in os.listdir(f"/proc/{pid}/task")}
    assert len(nices) >= 4  # main, receiver, web, encoder, component threads
    assert set(nices.values()) == {min(19, base + WEB_NICE)}, nices


def test_stop_ends_the_child_and_unlinks_the_ring(station) -> None:
    control, gcs = station
    control.new_frame()
    for cb in control._listeners:
        cb(control.status())
    _wait(lambda: gcs._ring is not None, what="a ring")
    ring = gcs._ring.name
    gcs.stop()
    # asked to stop, it ends by itself (0); on a machine too busy for that within STOP_TIMEOUT_S it is terminated
    assert gcs.exit_code in (0, -signal.SIGTERM) and not gcs.lost
    with pytest.raises(FileNotFoundError):
        shared_memory.SharedMemory(name=ring)
    conn = http.client.HTTPConnection("127.0.0.1", gcs.web_port, timeout=2)
    with pytest.raises(OSError):
        conn.request("GET", "/api/status")
        conn.getresponse()
    gcs.stop()  # idempotent


def test_the_child_dying_while_following_stops_follow(station, caplog) -> None:
    control, gcs = station
    control.select_target((0.4, 0.4, 0.2, 0.2))
    control.start_follow()
    os.kill(gcs._process.pid, signal.SIGKILL)
    _wait(lambda: gcs.lost, what="the loss noticed")
    assert control.calls[-1] == ("stop_follow",)
    assert control.status().state == "TRACKING"  # hold, tracking goes on
    assert gcs.exit_code == -signal.SIGKILL
    assert any("ended unasked" in r.getMessage() and r.levelno == logging.ERROR for r in caplog.records)


def test_the_child_dying_while_not_following_commands_nothing(station) -> None:
    control, gcs = station
    os.kill(gcs._process.pid, signal.SIGKILL)
    _wait(lambda: gcs.lost, what="the loss noticed")
    assert control.calls == []


def test_the_child_exits_when_its_pipe_closes(station) -> None:
    _, gcs = station
    gcs._down.close()  # what the child sees when this process dies
    # it stops its parts, then leaves without the interpreter's finalization, which at nice +10 beside busy
    # nice-0 work once took over 60 s in CI (0.4 s now with 8 CPU-bound processes beside it; the bound is generous)
    gcs._process.join(timeout=60.0)
    # the handle's own thread reaps it too (it saw the pipe close): whichever waitpid loses reads no code yet
    _wait(lambda: gcs._process.exitcode is not None, what="the process's exit code")
    assert gcs._process.exitcode == 0
    _wait(lambda: gcs.exit_code == 0, what="the handle's exit code")


def test_only_operator_calls_are_run(station) -> None:
    control, gcs = station
    assert gcs._run_call("land", ())[:2] == ("error", "ValueError")
    assert gcs._run_call("add_status_listener", (print,))[:2] == ("error", "ValueError")
    assert control.calls == [] and "add_status_listener" not in OPERATOR_CALLS


def test_a_start_that_fails_in_the_child_raises_here_with_its_reason(tmp_path) -> None:
    from app.gcs import GcsError

    missing = tmp_path / "no-such.key"
    cfg = _cfg(web={"port": 0, "bind": "127.0.0.2", "token_file": str(missing)})
    with pytest.raises(GcsError, match="no-such.key"):
        start_ground_station(FakeControl(), cfg)
