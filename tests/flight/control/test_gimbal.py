"""The pure gimbal pitch control (flight.control.gimbal), the link's gimbal channel on a fake backend, and the proof that
without a gimbal the follow controller's outputs are those of the fixed mount."""
from __future__ import annotations

import math
from dataclasses import replace

import pytest

from flight.control import controller as ctl
from flight.control.follow_config import FollowConfig
from flight.control.gimbal import (
    GimbalCmd,
    GimbalConfig,
    GimbalInfo,
    GimbalState,
    camera_through_gimbal,
    clamp_pitch,
    gimbal_step,
    pitch_limits,
    pitch_yaw_from_quaternion,
    quaternion_from_pitch_yaw,
)
from flight.control.types import CameraModel, CommandRejected, ConfigError, Observation, VehicleState
from flight.link.gimbal_link import GimbalChannel

CAM = CameraModel(mount_pitch_down_deg=30.0)
CFG = GimbalConfig()
LIMITS = (-90.0, 10.0)


def _vehicle(gimbal_pitch_deg: float = -30.0, t: float = 0.0) -> VehicleState:
    return VehicleState(time_s=t, ned_position_m=(0.0, 0.0, -12.0), ned_velocity_m_s=(0.0, 0.0, 0.0), yaw_deg=0.0,
                        roll_deg=0.0, pitch_deg=0.0, relative_alt_m=12.0, armed=True, in_air=True,
                        gimbal_pitch_deg=gimbal_pitch_deg, gimbal_yaw_deg=0.0)


def _obs(cy: float, t: float, score: float = 1.0, valid: bool = True) -> Observation:
    return Observation(box_norm=(0.45, cy - 0.05, 0.1, 0.1), score=score, capture_time_s=t, valid=valid)


@pytest.mark.parametrize(("cy", "direction"), [(0.7, -1), (0.3, 1), (0.5, 0)])
def test_vertical_error_drives_the_pitch(cy: float, direction: int) -> None:
    """Target below the centre -> pitch down (more negative); above -> up; centred -> stays."""
    st = GimbalState()
    st, _ = gimbal_step(st, None, _vehicle(), CAM, CFG, LIMITS, 0.0)
    st, cmd = gimbal_step(st, _obs(cy, 0.05), _vehicle(), CAM, CFG, LIMITS, 0.05)
    moved = cmd.pitch_deg + 30.0
    assert math.copysign(1, moved) == direction or (direction == 0 and moved == 0.0)
    assert abs(moved) <= CFG.max_rate_deg_s * 0.05 + 1e-9  # rate limited
    assert cmd.yaw_deg == 0.0  # the vehicle yaws, not the gimbal


def test_converges_to_the_target_and_respects_the_limits() -> None:
    """Closed on a simple gimbal model: the target seen 12 deg below the axis ends centred; never beyond limits."""
    target_depression_deg = 42.0
    pitch = -30.0
    st = GimbalState()
    t = 0.0
    for _ in range(200):
        below = target_depression_deg + pitch  # target angle below the optical axis
        y_norm = 0.5 + math.tan(math.radians(below)) * CAM.fy_px / CAM.height_px
        st, cmd = gimbal_step(st, _obs(y_norm, t), _vehicle(pitch, t), CAM, CFG, LIMITS, t)
        assert LIMITS[0] <= cmd.pitch_deg <= LIMITS[1]
        pitch = cmd.pitch_deg  # an ideal gimbal
        t += 0.05
    assert pitch == pytest.approx(-target_depression_deg, abs=CFG.dead_band_deg + 0.05)
    # a target beyond the limit: held at the limit
    st2, cmd = GimbalState(), None
    for i in range(200):
        st2, cmd = gimbal_step(st2, _obs(0.99, i * 0.05), _vehicle(-89.0, i * 0.05), CAM, CFG, (-60.0, 10.0),
                               i * 0.05)
    assert cmd is not None and cmd.pitch_deg == -60.0


@pytest.mark.parametrize("obs", [None, "invalid", "low_score", "old"])
def test_no_usable_frame_holds_the_setpoint(obs) -> None:
    st, _ = gimbal_step(GimbalState(), _obs(0.8, 1.0), _vehicle(), CAM, CFG, LIMITS, 1.0)
    st, first = gimbal_step(st, None, _vehicle(), CAM, CFG, LIMITS, 2.0)  # reaches its target
    frame = {None: None, "invalid": _obs(0.2, 3.0, valid=False), "low_score": _obs(0.2, 3.0, score=0.1),
             "old": _obs(0.2, 0.5)}[obs]
    _, cmd = gimbal_step(st, frame, _vehicle(), CAM, CFG, LIMITS, 3.0, score_threshold=0.5)
    assert cmd.pitch_deg == pytest.approx(first.pitch_deg)


def test_limits_are_the_tighter_of_config_and_device() -> None:
    info = GimbalInfo(manager_compid=1, device_id=154, pitch_min_deg=-45.0, pitch_max_deg=30.0)
    assert pitch_limits(CFG, info) == (-45.0, 10.0)
    assert pitch_limits(CFG, None) == (-90.0, 10.0)
    assert clamp_pitch(GimbalCmd(-120.0, 0.0), -90.0, 30.0) == (GimbalCmd(-90.0, 0.0), True)
    assert clamp_pitch(GimbalCmd(math.nan, math.nan), -90.0, 30.0)[0].is_finite()


@pytest.mark.parametrize("bad", [{"enabled": "maybe"}, {"pitch_min_deg": 20.0, "pitch_max_deg": 10.0},
                                 {"max_rate_deg_s": 0.0}, {"gain": 2.0}])
def test_config_is_strict(bad: dict) -> None:
    with pytest.raises(ConfigError):
        GimbalConfig(**bad)


@pytest.mark.parametrize(("pitch", "yaw"), [(-30.0, 0.0), (-89.0, 45.0), (15.0, -170.0)])
def test_quaternion_round_trip(pitch: float, yaw: float) -> None:
    assert pitch_yaw_from_quaternion(quaternion_from_pitch_yaw(pitch, yaw)) == pytest.approx((pitch, yaw), abs=1e-6)


def test_camera_through_gimbal() -> None:
    assert camera_through_gimbal(CAM, _vehicle(-45.0)).mount_pitch_down_deg == 45.0
    assert camera_through_gimbal(CAM, _vehicle(math.nan)) is CAM


def test_without_a_gimbal_the_controller_outputs_are_identical() -> None:
    """The camera the pipeline hands the controller without a gimbal attitude is the fixed mount itself, so a whole
    follow sequence gives the same commands and states."""
    config = FollowConfig.from_dict({"distance_mode": "ground_range", "follow_distance_m": 22})
    vehicle = _vehicle(math.nan)
    state = ctl.engage(ctl.initial_state(config), _obs(0.6, 0.0), vehicle, 0.0, config)
    a = b = state
    for k in range(1, 40):
        obs = _obs(0.6 + 0.002 * k, k * 0.05)
        veh = replace(vehicle, time_s=k * 0.05, yaw_deg=0.3 * k)
        a, cmd_a, st_a = ctl.step(a, obs, veh, veh.yaw_deg, CAM, config, k * 0.05)
        b, cmd_b, st_b = ctl.step(b, obs, veh, veh.yaw_deg, camera_through_gimbal(CAM, veh), config, k * 0.05)
        assert cmd_a == cmd_b and st_a == st_b
    assert a == b


def test_with_a_gimbal_the_range_uses_its_pitch() -> None:
    """A target centred by a gimbal at -40 deg, 12 m up: ground range = 12 / tan(40 deg + half the box)."""
    config = FollowConfig.from_dict({"distance_mode": "ground_range", "follow_distance_m": 22})
    veh = _vehicle(-40.0)
    obs = Observation(box_norm=(0.45, 0.45, 0.1, 0.05), score=1.0, capture_time_s=0.0)
    state = ctl.engage(ctl.initial_state(config), obs, veh, 0.0, config)
    state, _, status = ctl.step(state, replace(obs, capture_time_s=0.05), veh, 0.0, camera_through_gimbal(CAM, veh),
                                config, 0.05)
    below = CAM.elevation_below_axis_deg(0.5)
    assert status.diagnostics["range_m"] == pytest.approx(12.0 / math.tan(math.radians(40.0 + below)), rel=1e-3)


class _FakeGimbalBackend:
    def __init__(self, refuse: bool = False) -> None:
        self.calls: list[tuple] = []
        self.refuse = refuse

    def gimbal_info(self) -> GimbalInfo:
        return GimbalInfo(manager_compid=1, device_id=154, pitch_min_deg=-90.0, pitch_max_deg=30.0)

    def take_gimbal_control(self) -> None:
        self.calls.append(("take",))
        if self.refuse:
            raise CommandRejected("gimbal: take control", "MAV_RESULT_DENIED")

    def release_gimbal_control(self) -> None:
        self.calls.append(("release",))

    def send_gimbal_setpoint(self, cmd: GimbalCmd) -> None:
        self.calls.append(("send", cmd.pitch_deg))


def test_gimbal_channel_takes_control_once_streams_fresh_setpoints_and_releases() -> None:
    now = [0.0]
    backend = _FakeGimbalBackend()
    ch = GimbalChannel(backend, lambda: now[0], command_timeout_s=0.5)
    assert ch.command(GimbalCmd(-120.0, 0.0))  # clamped to the device's -90
    assert ch.command(GimbalCmd(-40.0, 0.0))
    ch.send_due(0.1)
    now[0] = 1.0
    ch.send_due(1.0)  # stale: not repeated (the gimbal holds its last angle)
    ch.release()
    ch.release()
    assert backend.calls == [("take",), ("send", -40.0), ("release",)]
    assert ch.clamped == 1 and ch.sent == 1 and not ch.controlled


def test_gimbal_channel_refused_control_means_fixed_mount_until_released() -> None:
    backend = _FakeGimbalBackend(refuse=True)
    ch = GimbalChannel(backend, lambda: 0.0, command_timeout_s=0.5)
    assert not ch.command(GimbalCmd(-40.0, 0.0))
    assert not ch.command(GimbalCmd(-40.0, 0.0))  # not asked again during this follow
    ch.send_due(0.0)
    assert backend.calls == [("take",)]
    ch.release()  # next follow: asks again
    assert not ch.command(GimbalCmd(-40.0, 0.0))
    assert backend.calls == [("take",), ("take",)]


def test_a_backend_without_gimbal_support_reports_none() -> None:
    ch = GimbalChannel(object(), lambda: 0.0, command_timeout_s=0.5)
    assert ch.info() is None and not ch.command(GimbalCmd(-40.0, 0.0))
