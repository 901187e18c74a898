"""The camera's own motion in the image when the vehicle turns (flight.control.box_range.point_after_turn_px):
a level camera shifts a still point sideways by the focal length's tangent, a tilted one also bends it along the
horizon's curve, a camera looking straight down turns the image about its centre, and a turn and its reverse
bring a point back."""
from __future__ import annotations

import math

import pytest

from flight.control.box_range import point_after_turn_px
from flight.control.types import CameraModel


def test_a_level_camera_turning_right_moves_the_centre_left_by_the_focal_tangent() -> None:
    cam = CameraModel(mount_pitch_down_deg=0.0)
    x, y = point_after_turn_px(cam, 320.0, 180.0, 10.0)
    assert x == pytest.approx(320.0 - cam.fx_px * math.tan(math.radians(10.0)))
    assert y == pytest.approx(180.0)
    assert point_after_turn_px(cam, 320.0, 180.0, -10.0)[0] == pytest.approx(320.0 + cam.fx_px * math.tan(
        math.radians(10.0)))


def test_a_tilted_camera_moves_a_point_off_the_centre_row_up_or_down_as_well() -> None:
    cam = CameraModel(mount_pitch_down_deg=30.0)
    x, y = point_after_turn_px(cam, 320.0, 180.0, 10.0)
    assert x < 320.0 and y > 180.0  # the ground ahead swings left and, away from the centre column, lower


def test_a_camera_looking_down_turns_the_image_about_its_centre() -> None:
    cam = CameraModel(hfov_deg=90.0, vfov_deg=90.0, width_px=400, height_px=400, mount_pitch_down_deg=90.0)
    assert point_after_turn_px(cam, 200.0, 200.0, 30.0) == pytest.approx((200.0, 200.0))
    x, y = point_after_turn_px(cam, 300.0, 200.0, 90.0)  # the point on the right is ahead after a right turn
    assert (x, y) == pytest.approx((200.0, 100.0))


@pytest.mark.parametrize("pitch", [0.0, 30.0, 60.0])
def test_a_turn_and_its_reverse_bring_a_point_back(pitch) -> None:
    cam = CameraModel(mount_pitch_down_deg=pitch)
    x, y = point_after_turn_px(cam, 100.0, 300.0, 15.0)
    assert point_after_turn_px(cam, x, y, -15.0) == pytest.approx((100.0, 300.0))


def test_a_point_the_turn_takes_behind_the_camera_is_put_at_the_edge_it_left_by() -> None:
    cam = CameraModel(mount_pitch_down_deg=0.0)
    assert point_after_turn_px(cam, 320.0, 180.0, 120.0) == (0.0, 180.0)
    assert point_after_turn_px(cam, 320.0, 180.0, -120.0) == (640.0, 180.0)
