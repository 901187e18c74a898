"""flight/control/frames.py: the body/NED and body/camera rotations are inverses and point the documented way."""
from __future__ import annotations

import pytest

from flight.control.frames import body_to_camera, body_to_ned, camera_to_body, ned_to_body


@pytest.mark.parametrize(("yaw_deg", "north", "east"), [(0.0, 1.0, 0.0), (90.0, 0.0, 1.0), (180.0, -1.0, 0.0),
                                                         (-90.0, 0.0, -1.0)])
def test_forward_points_along_the_heading(yaw_deg: float, north: float, east: float) -> None:
    assert body_to_ned(1.0, 0.0, yaw_deg) == pytest.approx((north, east), abs=1e-12)


@pytest.mark.parametrize("yaw_deg", [0.0, 33.0, 179.0, -120.0])
def test_body_ned_round_trip(yaw_deg: float) -> None:
    assert ned_to_body(*body_to_ned(1.5, -0.7, yaw_deg), yaw_deg) == pytest.approx((1.5, -0.7))


def test_a_pitched_camera_looks_forward_and_down() -> None:
    # the optical axis of a camera pitched 30 deg down is forward and down in the body frame
    fwd, right, down = camera_to_body(0.0, 0.0, 1.0, 30.0)
    assert (fwd, right, down) == pytest.approx((0.8660254, 0.0, 0.5))
    # image x is body right, whatever the pitch
    assert camera_to_body(1.0, 0.0, 0.0, 30.0) == pytest.approx((0.0, 1.0, 0.0))


@pytest.mark.parametrize("pitch_deg", [0.0, 20.0, 45.0, 90.0])
def test_body_camera_round_trip(pitch_deg: float) -> None:
    assert camera_to_body(*body_to_camera(3.0, -1.0, 2.0, pitch_deg), pitch_deg) == pytest.approx((3.0, -1.0, 2.0))
