"""The safety envelope: speed and yaw limits, slew limits, geofence, altitude band; finite for any input."""
from __future__ import annotations

import math

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from flight.control.frames import body_to_ned
from flight.control.safety import SafetyLimits, apply_safety, within_limits
from flight.control.types import ConfigError, VehicleState, VelocityBodyCmd

LIMITS = SafetyLimits()


def _vehicle(n: float = 0.0, e: float = 0.0, alt: float = 10.0, yaw: float = 0.0) -> VehicleState:
    return VehicleState(time_s=0.0, ned_position_m=(n, e, -alt), yaw_deg=yaw, relative_alt_m=alt)


def _apply(cmd: VelocityBodyCmd, vehicle: VehicleState | None = None, prev: VelocityBodyCmd | None = None,
           dt: float = 10.0) -> VelocityBodyCmd:
    # dt 10 s is beyond max_slew_dt_s, and prev == cmd by default: the slew limit is out of the way
    return apply_safety(cmd, prev if prev is not None else cmd, vehicle or _vehicle(), LIMITS, dt).cmd


@pytest.mark.parametrize(
    ("cmd", "expected"),
    [
        (VelocityBodyCmd(forward_m_s=100.0), VelocityBodyCmd(forward_m_s=LIMITS.max_forward_m_s)),
        (VelocityBodyCmd(forward_m_s=-100.0), VelocityBodyCmd(forward_m_s=-LIMITS.max_backward_m_s)),
        (VelocityBodyCmd(right_m_s=-100.0), VelocityBodyCmd(right_m_s=-LIMITS.max_lateral_m_s)),
        (VelocityBodyCmd(down_m_s=100.0), VelocityBodyCmd(down_m_s=LIMITS.max_down_m_s)),
        (VelocityBodyCmd(down_m_s=-100.0), VelocityBodyCmd(down_m_s=-LIMITS.max_up_m_s)),
        (VelocityBodyCmd(yawspeed_deg_s=1e9), VelocityBodyCmd(yawspeed_deg_s=LIMITS.max_yaw_rate_deg_s)),
        (VelocityBodyCmd(yawspeed_deg_s=-1e9), VelocityBodyCmd(yawspeed_deg_s=-LIMITS.max_yaw_rate_deg_s)),
        (VelocityBodyCmd(1.0, -0.5, 0.2, 10.0), VelocityBodyCmd(1.0, -0.5, 0.2, 10.0)),  # inside: untouched
        (VelocityBodyCmd(math.nan, math.inf, -math.inf, math.nan), VelocityBodyCmd()),
    ],
)
def test_speed_limits_per_axis(cmd: VelocityBodyCmd, expected: VelocityBodyCmd) -> None:
    out = apply_safety(cmd, cmd, _vehicle(), LIMITS, 10.0).cmd
    assert out == expected


def test_non_finite_prev_and_dt() -> None:
    out = apply_safety(VelocityBodyCmd(forward_m_s=1.0), VelocityBodyCmd(math.nan), _vehicle(), LIMITS, 0.02).cmd
    assert out.forward_m_s == pytest.approx(LIMITS.max_forward_accel_m_s2 * 0.02)
    out = apply_safety(VelocityBodyCmd(forward_m_s=1.0), VelocityBodyCmd(), _vehicle(), LIMITS, math.nan).cmd
    assert out.forward_m_s == 0.0  # unknown dt: no change allowed


@pytest.mark.parametrize(
    ("axis", "accel"),
    [("forward_m_s", LIMITS.max_forward_accel_m_s2), ("right_m_s", LIMITS.max_lateral_accel_m_s2),
     ("down_m_s", LIMITS.max_vertical_accel_m_s2), ("yawspeed_deg_s", LIMITS.max_yaw_accel_deg_s2)],
)
@pytest.mark.parametrize("sign", [1.0, -1.0])
def test_slew_limit_per_axis(axis: str, accel: float, sign: float) -> None:
    cmd = VelocityBodyCmd(**{axis: sign * 1000.0})
    result = apply_safety(cmd, VelocityBodyCmd(), _vehicle(), LIMITS, 0.02)
    assert getattr(result.cmd, axis) == pytest.approx(sign * accel * 0.02)
    assert "slew" in result.limited


def test_slew_credits_at_most_max_slew_dt() -> None:
    out = apply_safety(VelocityBodyCmd(forward_m_s=8.0), VelocityBodyCmd(), _vehicle(), LIMITS, 60.0).cmd
    assert out.forward_m_s == pytest.approx(LIMITS.max_forward_accel_m_s2 * LIMITS.max_slew_dt_s)


@pytest.mark.parametrize(
    ("north", "east", "yaw", "forward", "right", "outward_allowed"),
    [
        (150.0, 0.0, 0.0, 3.0, 0.0, False),  # outside, flying further out: stopped
        (150.0, 0.0, 180.0, 3.0, 0.0, True),  # outside, flying home: kept
        (0.0, -120.0, 90.0, 2.0, 0.0, True),  # west of home facing east: inwards
        (0.0, -120.0, 270.0, 2.0, 0.0, False),
        (50.0, 0.0, 0.0, 3.0, 0.0, True),  # inside: anything goes
    ],
)
def test_geofence_allows_only_the_way_back(north: float, east: float, yaw: float, forward: float, right: float,
                                           outward_allowed: bool) -> None:
    result = apply_safety(VelocityBodyCmd(forward, right), VelocityBodyCmd(forward, right),
                          _vehicle(north, east, yaw=yaw), LIMITS, 10.0)
    if outward_allowed:
        assert result.cmd.forward_m_s == pytest.approx(forward)
    else:
        assert result.cmd.forward_m_s == pytest.approx(0.0, abs=1e-9)
        assert "geofence" in result.limited


def test_geofence_keeps_the_inward_part_of_an_oblique_command() -> None:
    # outside to the north, facing east: forward is east (tangential), right is south (towards home)
    vehicle = _vehicle(120.0, 0.0, yaw=90.0)
    out = apply_safety(VelocityBodyCmd(2.0, 2.0), VelocityBodyCmd(2.0, 2.0), vehicle, LIMITS, 10.0).cmd
    vn, ve = body_to_ned(out.forward_m_s, out.right_m_s, 90.0)
    assert vn == pytest.approx(-2.0)  # right of east-facing = south = home-wards: kept in full
    assert ve == pytest.approx(0.0, abs=1e-9)  # tangential part removed


def test_geofence_without_a_position_stops_horizontal_motion_only() -> None:
    vehicle = VehicleState(time_s=0.0, relative_alt_m=10.0)  # NaN position and yaw
    out = _apply(VelocityBodyCmd(2.0, 1.0, 0.5, 20.0), vehicle)
    assert (out.forward_m_s, out.right_m_s) == (0.0, 0.0)
    assert out.down_m_s == pytest.approx(0.5) and out.yawspeed_deg_s == pytest.approx(20.0)


@pytest.mark.parametrize(
    ("alt", "down", "expected"),
    [
        (10.0, 1.0, 1.0),  # well inside the band
        (2.5, 1.5, 0.5),  # 0.5 m above the floor: at most 0.5 m / vertical_brake_s
        (2.0, 1.0, 0.0),  # at the floor: no descent
        (1.0, 1.0, 0.0),  # below the floor: no descent ...
        (1.0, -1.0, -1.0),  # ... but climbing back is fine
        (39.5, -2.0, -0.5),  # near the ceiling
        (45.0, -1.0, 0.0),  # above the ceiling: no climb
        (45.0, 1.0, 1.0),  # descending back is fine
        (math.nan, 1.0, 0.0),  # unknown altitude: no vertical motion
    ],
)
def test_altitude_floor_and_ceiling(alt: float, down: float, expected: float) -> None:
    out = _apply(VelocityBodyCmd(down_m_s=down), _vehicle(alt=alt))
    assert out.down_m_s == pytest.approx(expected)


def test_no_geofence_when_disabled() -> None:
    limits = SafetyLimits(geofence_radius_m=None)
    out = apply_safety(VelocityBodyCmd(3.0), VelocityBodyCmd(3.0), _vehicle(5000.0), limits, 10.0).cmd
    assert out.forward_m_s == 3.0


@pytest.mark.parametrize(
    ("kwargs", "fragment"),
    [
        ({"max_forward_m_s": -1.0}, "limits.max_forward_m_s=-1.0"),
        ({"max_yaw_rate_deg_s": math.nan}, "limits.max_yaw_rate_deg_s"),
        ({"altitude_floor_m": 50.0}, "limits.altitude_ceiling_m"),
        ({"geofence_radius_m": 0.0}, "limits.geofence_radius_m=0.0"),
        ({"max_forward_accel_m_s2": "fast"}, "limits.max_forward_accel_m_s2='fast'"),
    ],
)
def test_limits_validation_names_key_value_and_range(kwargs: dict, fragment: str) -> None:
    with pytest.raises(ConfigError) as err:
        SafetyLimits(**kwargs)
    assert fragment in str(err.value) and "allowed" in str(err.value)


anything = st.floats(allow_nan=True, allow_infinity=True, width=64)
cmds = st.builds(VelocityBodyCmd, anything, anything, anything, anything)
vehicles = st.builds(
    lambda n, e, alt, yaw: VehicleState(time_s=0.0, ned_position_m=(n, e, -alt if math.isfinite(alt) else alt),
                                        yaw_deg=yaw, relative_alt_m=alt),
    anything, anything, anything, anything,
)


@settings(max_examples=400, deadline=None)
@given(cmd=cmds, prev=cmds, vehicle=vehicles, dt=anything)
def test_property_output_is_finite_and_within_limits(cmd: VelocityBodyCmd, prev: VelocityBodyCmd,
                                                     vehicle: VehicleState, dt: float) -> None:
    out = apply_safety(cmd, prev, vehicle, LIMITS, dt).cmd
    assert within_limits(out, LIMITS)


@settings(max_examples=200, deadline=None)
@given(cmd=cmds, prev=cmds, dt=st.floats(0.0, 1.0))
def test_property_slew_holds_inside_the_envelope(cmd: VelocityBodyCmd, prev: VelocityBodyCmd, dt: float) -> None:
    prev_ok = apply_safety(prev, prev, _vehicle(), LIMITS, 10.0).cmd
    out = apply_safety(cmd, prev_ok, _vehicle(), LIMITS, dt).cmd
    step = min(dt, LIMITS.max_slew_dt_s)
    assert abs(out.forward_m_s - prev_ok.forward_m_s) <= LIMITS.max_forward_accel_m_s2 * step + 1e-9
    assert abs(out.yawspeed_deg_s - prev_ok.yawspeed_deg_s) <= LIMITS.max_yaw_accel_deg_s2 * step + 1e-9
    assert abs(out.down_m_s - prev_ok.down_m_s) <= LIMITS.max_vertical_accel_m_s2 * step + 1e-9
