"""Crops and augmentation: exact geometry without augmentation, determinism under a seed, flip, bounds."""
from __future__ import annotations

import numpy as np

from tracker.train.augmentation import SEARCH_AUG, TEMPLATE_AUG, AugmentParams, augmented_crop, context_size

NONE = AugmentParams(shift_px=0, scale=0, blur=0, flip=0, color=0, gray=0)


def _frame() -> np.ndarray:
    img = np.full((360, 640, 3), 40, np.uint8)
    img[100:130, 200:240] = 255  # the target: 40 x 30 px at (200, 100)
    return img


def test_no_augmentation_centres_the_target_at_context_scale():
    scale = 127 / context_size(40, 30)
    for size, centre in ((287, 143.0), (127, 63.0)):
        crop, (x1, y1, x2, y2) = augmented_crop(_frame(), (200, 100, 40, 30), size, NONE, np.random.default_rng(0))
        assert crop.shape == (size, size, 3) and crop.dtype == np.float32
        assert abs((x1 + x2) / 2 - centre) < 1e-6 and abs((y1 + y2) / 2 - centre) < 1e-6
        assert abs((x2 - x1) - 40 * scale) < 1e-6 and abs((y2 - y1) - 30 * scale) < 1e-6
        ys, xs = np.nonzero(crop[..., 0] > 150)
        assert abs(xs.min() - x1) <= 1.5 and abs(xs.max() - x2) <= 1.5
        assert abs(ys.min() - y1) <= 1.5 and abs(ys.max() - y2) <= 1.5


def test_padding_uses_the_frame_mean():
    img = _frame()
    crop, _ = augmented_crop(img, (0, 0, 40, 30), 287, NONE, np.random.default_rng(0))
    assert np.allclose(crop[0, 0], img.reshape(-1, 3).mean(axis=0), atol=0.6)


def test_same_seed_same_pair_different_seed_different():
    a = augmented_crop(_frame(), (200, 100, 40, 30), 287, SEARCH_AUG, np.random.default_rng(42))
    b = augmented_crop(_frame(), (200, 100, 40, 30), 287, SEARCH_AUG, np.random.default_rng(42))
    c = augmented_crop(_frame(), (200, 100, 40, 30), 287, SEARCH_AUG, np.random.default_rng(43))
    assert np.array_equal(a[0], b[0]) and a[1] == b[1]
    assert a[1] != c[1]


def test_shift_and_scale_stay_in_their_ranges():
    rng = np.random.default_rng(0)
    centres = []
    for _ in range(200):
        _, (x1, y1, x2, y2) = augmented_crop(_frame(), (200, 100, 40, 30), 287,
                                             AugmentParams(shift_px=64, scale=0.18, blur=0, flip=0, color=0), rng)
        centres.append(((x1 + x2) / 2, (y1 + y2) / 2))
    c = np.array(centres)
    # centre offset <= shift / (1 - scale) in crop pixels, and it does move
    assert np.all(np.abs(c - 143) <= 64 / 0.82 + 1e-6)
    assert c[:, 0].std() > 15


def test_flip_mirrors_image_and_box():
    crop, box = augmented_crop(_frame(), (150, 100, 40, 30), 287, NONE, np.random.default_rng(0))
    fcrop, fbox = augmented_crop(_frame(), (150, 100, 40, 30), 287,
                                 AugmentParams(shift_px=0, scale=0, blur=0, flip=1.0, color=0), np.random.default_rng(0))
    assert np.allclose(fcrop, crop[:, ::-1])
    assert np.allclose(fbox, (286 - box[2], box[1], 286 - box[0], box[3]))


def test_colour_and_blur_change_pixels_not_geometry():
    base, box = augmented_crop(_frame(), (200, 100, 40, 30), 127, NONE, np.random.default_rng(0))
    aug, box2 = augmented_crop(_frame(), (200, 100, 40, 30), 127,
                               AugmentParams(shift_px=0, scale=0, blur=1.0, flip=0, color=1.0), np.random.default_rng(0))
    assert box == box2 and not np.allclose(base, aug)
    assert TEMPLATE_AUG.blur == 0 and SEARCH_AUG.blur == 0.2
