"""AerialScene / synthetic_sequence: geometry of the camera, boxes, determinism, speed."""
from __future__ import annotations

import time

import cv2
import numpy as np
import pytest

from tracker.synthetic import AerialScene, SceneObject, make_object, synthetic_sequence
from tracker.types import BoxXYWH, TrackerError


@pytest.fixture(scope="module")
def scene() -> AerialScene:
    return AerialScene(seed=7, extent_m=120.0, px_per_m=6.0)


def test_render_shape_dtype_and_determinism(scene):
    objs = [make_object("car", 0.0, 0.0, 45.0, (40, 40, 200))]
    a, boxes_a = scene.render(objs, -30.0, 0.0, 25.0, 0.0, 40.0, 70.0, 320, 180)
    b, boxes_b = AerialScene(seed=7, extent_m=120.0, px_per_m=6.0).render(objs, -30.0, 0.0, 25.0, 0.0, 40.0,
                                                                         70.0, 320, 180)
    assert a.shape == (180, 320, 3) and a.dtype == np.uint8
    assert np.array_equal(a, b) and boxes_a == boxes_b
    other = AerialScene(seed=8, extent_m=120.0, px_per_m=6.0).render(objs, -30.0, 0.0, 25.0, 0.0, 40.0, 70.0,
                                                                     320, 180)[0]
    assert not np.array_equal(a, other)


def test_nadir_view_puts_object_at_image_centre(scene):
    # camera straight above the car, looking down: the car's box is centred in the image
    car = make_object("car", 0.0, 0.0, 0.0, (40, 40, 200))
    _, (box,) = scene.render([car], 0.0, 0.0, 30.0, 0.0, 90.0, 60.0, 400, 300)
    assert isinstance(box, BoxXYWH)
    cx, cy = box.center
    assert abs(cx - 200) < 3 and abs(cy - 150) < 3
    # heading north with yaw 0 at nadir: north is image-up, so the car is taller than wide
    assert box.h > box.w
    # pinhole: 4.5 m long car at 30 m with f = 200/tan(30 deg) ~ 346 px -> ~52 px (plus roof perspective)
    assert 45 < box.h < 75


def test_object_behind_camera_or_out_of_view_is_none(scene):
    car = make_object("car", 0.0, 0.0, 0.0, (40, 40, 200))
    # camera 30 m north of the car, looking north (away from it)
    _, (box,) = scene.render([car], 30.0, 0.0, 20.0, 0.0, 30.0, 60.0, 320, 180)
    assert box is None
    # looking east: the car is far to the side, outside the field of view
    _, (box,) = scene.render([car], 0.0, -40.0, 20.0, 180.0, 30.0, 60.0, 320, 180)
    assert box is None


def test_sky_above_horizon_ground_below(scene):
    img, _ = scene.render([], 0.0, 0.0, 20.0, 0.0, 5.0, 70.0, 320, 180)
    top, bottom = img[:10].astype(float), img[-10:].astype(float)
    # the sky is bluish (B > R) and smooth; the ground below the horizon is textured
    assert top[..., 0].mean() > top[..., 2].mean()
    assert bottom.std(axis=(0, 1)).mean() > 2 * top.std(axis=(0, 1)).mean()


def test_yaw_moves_object_to_the_side(scene):
    car = make_object("car", 0.0, 0.0, 0.0, (40, 40, 200))
    # camera south of the car looking north; yawing right (clockwise) moves the car to the left of the image
    _, (centre,) = scene.render([car], -30.0, 0.0, 20.0, 0.0, 30.0, 70.0, 320, 180)
    _, (right,) = scene.render([car], -30.0, 0.0, 20.0, 10.0, 30.0, 70.0, 320, 180)
    assert centre is not None and right is not None
    assert right.center[0] < centre.center[0] - 20


def test_bad_arguments_raise(scene):
    with pytest.raises(TrackerError, match="cam_alt_m"):
        scene.render([], 0, 0, 0.0, 0, 45, 70, 320, 180)
    with pytest.raises(TrackerError, match="kind"):
        scene.render([SceneObject("boat", 0, 0, 0, 1, 1, 1, (0, 0, 0))], -20, 0, 20, 0, 45, 70, 320, 180)
    with pytest.raises(TrackerError, match="hfov"):
        scene.render([], 0, 0, 20, 0, 45, 0.0, 320, 180)


def test_render_640x360_is_fast():
    scene = AerialScene(seed=3)  # the demo's default size
    objs = [make_object("car", 0.0, 0.0, 30.0, (40, 40, 200)), make_object("person", 4.0, 2.0, 0.0, (0, 200, 0))]
    times = []
    for k in range(9):
        t0 = time.perf_counter()
        scene.render(objs, -40.0 + k, 0.0, 30.0, 0.0, 40.0, 70.0, 640, 360)
        times.append(time.perf_counter() - t0)
    # a few ms on an idle core; generous bound for a loaded CI machine
    assert float(np.median(times)) < 0.06


def test_synthetic_sequence_is_seeded_and_boxes_are_in_frame():
    frames, gt = synthetic_sequence(5, 8, width_px=320, height_px=180)
    frames2, gt2 = synthetic_sequence(5, 8, width_px=320, height_px=180)
    assert len(frames) == 8 and gt.shape == (8, 4)
    assert np.array_equal(gt, gt2) and all(np.array_equal(a, b) for a, b in zip(frames, frames2))
    assert np.all(gt[:, 2] > 2) and np.all(gt[:, 3] > 2)
    assert np.all(gt[:, 0] >= 0) and np.all(gt[:, 0] + gt[:, 2] <= 320)
    assert np.all(gt[:, 1] >= 0) and np.all(gt[:, 1] + gt[:, 3] <= 180)
    # the target moves between frames
    assert np.abs(np.diff(gt[:, :2], axis=0)).sum() > 1.0


def test_pair_generator_is_seeded_and_targets_are_visible():
    from tracker.train.data import SyntheticPairSource

    src = SyntheticPairSource(n_scenes=1, width_px=320, height_px=180, min_box_px=5.0, extent_m=120.0, px_per_m=5.0)
    a = src.sample(np.random.default_rng(11))
    b = src.sample(np.random.default_rng(11))
    c = src.sample(np.random.default_rng(12))
    assert np.array_equal(a[0], b[0]) and np.array_equal(a[2], b[2]) and a[1] == b[1] and a[3] == b[3]
    assert a[1] != c[1]
    for img, box in ((a[0], a[1]), (a[2], a[3])):
        x, y, w, h = box
        assert img.shape == (180, 320, 3)
        assert min(w, h) >= 5.0 and x > 0 and y > 0 and x + w < 320 and y + h < 180


def _reference_sky_and_haze(image, rot, k, alt_m, width_px, height_px):
    """The haze computed the straightforward way, in float per pixel: the fast path's reference."""
    xs, ys = np.meshgrid(np.linspace(0, width_px, width_px // 4 + 1), np.linspace(0, height_px, height_px // 4 + 1))
    rays = np.stack([xs, ys, np.ones_like(xs)], axis=-1) @ np.linalg.inv(k).T @ rot
    rays /= np.linalg.norm(rays, axis=-1, keepdims=True)
    down = cv2.resize(rays[..., 2].astype(np.float32), (width_px, height_px), interpolation=cv2.INTER_LINEAR)
    ground = down > 1e-3
    fog = np.where(ground, 1.0 - np.exp(-alt_m / np.maximum(down, 1e-3) / 900.0), 1.0)[..., None]
    hazed = image.astype(np.float64) * (1.0 - fog) + np.array([225.0, 215.0, 205.0]) * fog
    up = np.clip(-down * 3.0, 0.0, 1.0)[..., None]
    sky = np.array([225.0, 215.0, 205.0]) * (1.0 - up) + np.array([215.0, 160.0, 110.0]) * up
    return np.clip(np.where(ground[..., None], hazed, sky), 0, 255).astype(np.uint8)


# (north, east, alt, yaw, pitch down, roll): the demo's view, a yaw-only turn (the haze cache is reused), a new
# altitude, the horizon in view, the sky (camera above the horizon), a rolled camera, and back to the first
_VIEWS = [(-25.0, 0.0, 12.0, 0.0, 30.0, 0.0), (-25.0, 2.0, 12.0, 15.0, 30.0, 0.0), (-25.0, 2.0, 14.5, 15.0, 30.0, 0.0),
          (-40.0, 0.0, 12.0, 5.0, 8.0, 0.0), (-40.0, 0.0, 12.0, 5.0, -4.0, 0.0), (-20.0, -5.0, 20.0, 350.0, 45.0, 7.0),
          (-25.0, 0.0, 12.0, 0.0, 30.0, 0.0)]


def test_fast_render_matches_the_straightforward_reference(monkeypatch):
    objs = [make_object("car", 0.0, 0.0, 30.0, (40, 40, 200)), make_object("truck", 8.0, -6.0, 100.0, (200, 200, 60)),
            make_object("person", 3.0, 4.0, 0.0, (30, 160, 230))]
    fast = AerialScene(seed=5, extent_m=150.0, px_per_m=6.0)
    fast_views = [fast.render(objs, n, e, alt, yaw, pitch, 80.0, 320, 180, cam_roll_deg=roll)
                  for n, e, alt, yaw, pitch, roll in _VIEWS]
    # one scene for all views (its cached haze weights reused or replaced) renders exactly as a fresh scene each
    for (n, e, alt, yaw, pitch, roll), (img, _) in zip(_VIEWS[1:], fast_views[1:]):
        fresh = AerialScene(seed=5, extent_m=150.0, px_per_m=6.0)
        assert np.array_equal(img, fresh.render(objs, n, e, alt, yaw, pitch, 80.0, 320, 180, cam_roll_deg=roll)[0])
    monkeypatch.setattr(AerialScene, "_sky_and_haze", lambda self, *args: _reference_sky_and_haze(*args))
    ref = AerialScene(seed=5, extent_m=150.0, px_per_m=6.0)
    for (n, e, alt, yaw, pitch, roll), (img, boxes) in zip(_VIEWS, fast_views):
        ref_img, ref_boxes = ref.render(objs, n, e, alt, yaw, pitch, 80.0, 320, 180, cam_roll_deg=roll)
        assert boxes == ref_boxes  # the ground truth is exactly the same
        diff = np.abs(img.astype(np.int16) - ref_img.astype(np.int16))
        assert diff.max() <= 1 and diff.mean() < 0.75  # the uint8 blend rounds where the float one truncated
