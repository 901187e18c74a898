"""Where the target is, from one box: the horizontal bearing of the ray through a point of the image, and the range
by the follow's distance mode (box height against the lock-on box, or the box bottom's ray meeting flat ground).
Pure geometry for flight.control.controller; the camera model and the frame conversion come from below it.
"""
from __future__ import annotations

import math

from flight.control.follow_config import FollowConfig
from flight.control.frames import body_to_camera, camera_to_body
from flight.control.types import CameraModel, Observation, VehicleState

_MAX_RANGE_M = 10000.0  # range estimates are capped here: beyond it the number means nothing anyway
_MIN_SIZE_RATIO = 1e-3


def _level_ray(camera: CameraModel, x_norm: float, y_norm: float) -> tuple[float, float, float]:
    """Direction (forward, right, down) in the level body frame of the ray through a normalized image point."""
    x = (x_norm - 0.5) * camera.width_px / camera.fx_px
    y = (y_norm - 0.5) * camera.height_px / camera.fy_px
    return camera_to_body(x, y, 1.0, camera.mount_pitch_down_deg)


def horizontal_bearing_deg(camera: CameraModel, x_norm: float, y_norm: float) -> float:
    """Horizontal angle from the heading to the ray through (x_norm, y_norm), right positive.

    Not the image-plane angle: with the camera tilted down, a point off to the side lies at a wider horizontal
    bearing than its column suggests (30 deg at 30 deg tilt reads as 25.5 deg in the image).
    """
    fwd, right, _ = _level_ray(camera, x_norm, y_norm)
    return math.degrees(math.atan2(right, fwd))


def point_after_turn_px(camera: CameraModel, x_px: float, y_px: float, turn_deg: float) -> tuple[float, float]:
    """Where a still point of the world, seen at pixel (x_px, y_px), is seen after the vehicle turns `turn_deg`
    about the vertical (right positive): the camera's own motion in the image. Through the camera's tilt, so a
    turn also moves a point off the centre row up or down; a point that the turn takes behind the camera is
    returned at the image edge it left by, on its row."""
    fwd, right, down = _level_ray(camera, x_px / camera.width_px, y_px / camera.height_px)
    c, s = math.cos(math.radians(turn_deg)), math.sin(math.radians(turn_deg))
    x, y, z = body_to_camera(fwd * c + right * s, right * c - fwd * s, down, camera.mount_pitch_down_deg)
    if z <= 1e-6:
        return (0.0 if turn_deg > 0 else float(camera.width_px)), y_px
    return camera.width_px / 2.0 + camera.fx_px * x / z, camera.height_px / 2.0 + camera.fy_px * y / z


def _height_geometry(camera: CameraModel, x_norm: float, y_norm: float) -> float:
    """Ground range x image height of an upright target, up to its real height, for a box centred here.

    For a vertical segment of height H whose centre is seen along the ray r (unit depth along the optical axis,
    level-body components fwd, right), the image height is fy * H * fwd_r / depth, and the ground range is
    depth * |(fwd_r, right_r)|: so range = fy * H * fwd_r * |(fwd_r, right_r)| / height.
    """
    fwd, right, _ = _level_ray(camera, x_norm, y_norm)
    return fwd * math.hypot(fwd, right)


def range_estimate(
    obs: Observation, vehicle: VehicleState, camera: CameraModel, config: FollowConfig, ref_h: float,
    ref_center: tuple[float, float] = (0.5, 0.5),
) -> tuple[float, float]:
    """(range_m, size_ratio) from one box; NaN where the mode gives none."""
    x, y, w, h = obs.box_norm
    size_ratio = max(_MIN_SIZE_RATIO, h / ref_h) if ref_h is not None and math.isfinite(ref_h) and ref_h > 0 else math.nan
    if config.distance_mode == "box_height":
        # A box's height is not inversely proportional to the ground range when the camera is tilted: correct it
        # with the ray geometry of the box centre, now and at lock-on (_height_geometry). At lock-on the target is
        # taken to be at follow_distance_m, which only scales the error into metres (the same gains serve both
        # modes); no altitude is needed.
        geometry = _height_geometry(camera, x + w / 2.0, y + h / 2.0) / _height_geometry(camera, *ref_center)
        range_m = config.follow_distance_m * geometry / size_ratio if math.isfinite(size_ratio) else math.nan
    elif config.distance_mode == "ground_range":
        # The box bottom is where the target meets the (flat) ground: intersect its ray with the ground plane.
        fwd, right, down = _level_ray(camera, x + w / 2.0, y + h)
        horizontal = math.hypot(fwd, right)
        depression_deg = math.degrees(math.atan2(down, horizontal))
        alt = vehicle.relative_alt_m
        if alt is not None and math.isfinite(alt) and alt > 0.0 and depression_deg >= config.min_depression_deg:
            range_m = alt * horizontal / down + config.target_depth_m / 2.0  # near edge -> the target's centre
        else:
            range_m = math.nan
    else:
        range_m = math.nan
    if math.isfinite(range_m):
        range_m = min(_MAX_RANGE_M, range_m)
    return range_m, size_ratio
