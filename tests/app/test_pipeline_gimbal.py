"""app.pipeline.gimbal.GimbalLoop on a fake link: the camera the controller sees, `enabled: on` refusing to follow
without a gimbal, setpoints handed to the link, and the fallback to the fixed mount logged as events."""
from __future__ import annotations

import math

import pytest

from app.pipeline.gimbal import GimbalLoop
from flight.control.controller import EngageRefused
from flight.control.gimbal import GimbalCmd, GimbalConfig, GimbalInfo
from flight.control.types import CameraModel, Observation, VehicleState

CAM = CameraModel(mount_pitch_down_deg=30.0)
INFO = GimbalInfo(manager_compid=1, device_id=154, pitch_min_deg=-90.0, pitch_max_deg=30.0)


class FakeLink:
    def __init__(self, info: GimbalInfo | None, accept: bool = True) -> None:
        self.gimbal = info
        self.accept = accept
        self.sent: list[GimbalCmd] = []

    def send_gimbal(self, cmd: GimbalCmd) -> bool:
        self.sent.append(cmd)
        return self.accept


class FakeLog:
    def __init__(self) -> None:
        self.records: list[dict] = []

    def write(self, record: dict) -> None:
        self.records.append(record)


def _loop(enabled: str, link: FakeLink) -> tuple[GimbalLoop, FakeLog]:
    flog = FakeLog()
    return GimbalLoop(GimbalConfig(enabled=enabled), CAM, link, flog, score_threshold=0.3), flog


def _veh(pitch: float) -> VehicleState:
    return VehicleState(time_s=0.0, gimbal_pitch_deg=pitch)


OBS = Observation(box_norm=(0.45, 0.6, 0.1, 0.1), score=0.9, capture_time_s=1.0)


def test_the_controller_sees_the_gimbal_pitch_unless_off() -> None:
    loop, _ = _loop("auto", FakeLink(INFO))
    assert loop.camera_for(_veh(-45.0)).mount_pitch_down_deg == 45.0
    assert loop.camera_for(_veh(math.nan)) is CAM
    off, _ = _loop("off", FakeLink(INFO))
    assert off.camera_for(_veh(-45.0)) is CAM


def test_on_refuses_to_follow_without_a_gimbal_manager() -> None:
    loop, _ = _loop("on", FakeLink(None))
    with pytest.raises(EngageRefused, match="gimbal"):
        loop.check_engage()
    _loop("auto", FakeLink(None))[0].check_engage()
    _loop("on", FakeLink(INFO))[0].check_engage()


def test_setpoints_go_to_the_link_and_a_lost_gimbal_falls_back_with_events() -> None:
    link = FakeLink(INFO)
    loop, flog = _loop("auto", link)
    assert loop.step(None, _veh(-30.0), 0.0) is not None
    cmd = loop.step(OBS, _veh(-30.0), 0.1)
    assert cmd is not None and cmd.pitch_deg < -30.0 and link.sent[-1] == cmd  # target below centre: pitch down
    assert loop.step(OBS, _veh(math.nan), 0.2) is None  # the gimbal stopped reporting: fixed mount
    assert len(link.sent) == 2
    assert [r["event"] for r in flog.records] == ["gimbal_on", "gimbal_off"]
    assert loop.summary()["gimbal_steps"] == 2


@pytest.mark.parametrize(("enabled", "link"), [("off", FakeLink(INFO)), ("auto", FakeLink(None)),
                                               ("auto", FakeLink(INFO, accept=False))])
def test_nothing_is_commanded_without_a_usable_gimbal(enabled: str, link: FakeLink) -> None:
    loop, _ = _loop(enabled, link)
    assert loop.step(OBS, _veh(-30.0), 0.0) is None
    assert loop.summary()["gimbal_steps"] == 0
