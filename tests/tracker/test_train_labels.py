"""Training targets against hand-computed cases, including the reference's documented quirks."""
from __future__ import annotations

import math

import numpy as np

from tracker.train.labels import build_labels, cell_index


def test_cell_index_clips_to_grid():
    assert cell_index(63) == 0 and cell_index(78.9) == 0 and cell_index(79) == 1
    assert cell_index(-50) == 0 and cell_index(500) == 10 and cell_index(143) == 5


def test_centred_box_cls1_bands_and_negatives():
    # box 111..175 on both axes -> cells 3..7, w = h = 5, w//4 = 1
    lab = build_labels((111, 111, 175, 175), np.random.default_rng(0))
    pos = np.argwhere(lab.cls1 == 1)
    assert {tuple(p) for p in pos} == {(i, j) for i in range(4, 7) for j in range(4, 7)}
    band = lab.cls1[2:9, 2:9]
    assert np.all((band == -2) | (band == 1))
    assert (lab.cls1 == -2).sum() == 49 - 9
    # int(2.5 * 9) = 22 negatives, all outside the ignore band
    assert (lab.cls1 == 0).sum() == 22
    assert np.all(lab.cls1[2:9, 2:9] != 0)


def test_centred_box_soft_cls2_and_weights():
    lab = build_labels((111, 111, 175, 175), np.random.default_rng(0))
    # radius (2 + 2) * 4 = 16; cls2 threshold (16/1.2)^2 -> grid d^2 <= 10, max 10 -> d^2 = 160
    assert math.isclose(lab.cls2[5, 5], 1.0)
    assert math.isclose(lab.cls2[5, 6], 1 - 16 / 160, rel_tol=1e-6)
    assert math.isclose(lab.cls2[6, 6], 1 - 32 / 160, rel_tol=1e-6)
    assert lab.cls2[8, 6] == 0.0 and lab.cls2[5, 9] == 0.0  # grid d^2 = 10 (max) -> 0; 16 -> outside
    # weight threshold (16/1.5)^2 -> grid d^2 <= 5, max 5 -> d^2 = 80
    assert math.isclose(lab.loc_weight[5, 5], 1.0)
    assert math.isclose(lab.loc_weight[5, 6], 0.8, rel_tol=1e-6)
    assert math.isclose(lab.loc_weight[6, 6], 1 - 32 / 80, rel_tol=1e-6)
    assert lab.loc_weight[7, 6] == 0.0 and lab.loc_weight[8, 5] == 0.0
    # only the centre is > 0.8, so int(1/4) = 0 cells are boosted to 1.5
    assert not np.any(lab.loc_weight == 1.5)


def test_loc_targets_are_tanh_distances():
    lab = build_labels((111, 101, 175, 191), np.random.default_rng(0))
    # cell (5, 5) sits at crop pixel (143, 143): l = 32, r = 32, t = 42, b = 48
    expected = np.tanh(np.array([32, 32, 42, 48]) / 143)
    assert np.allclose(lab.loc[:, 5, 5], expected, atol=1e-6)
    # cell (0, 0) at (63, 63): l = -48 (outside the box), r = 112, t = -38, b = 128
    assert np.allclose(lab.loc[:, 0, 0], np.tanh(np.array([-48, 112, -38, 128]) / 143), atol=1e-6)


def test_weight_on_threshold_keeps_raw_d2_quirk():
    # SGDVIT_FACTS 7: box over cells 3..7 x 4..6 -> four cells keep the raw d^2 = 64 as IoU weight
    x1, x2 = 63 + 16 * 3, 63 + 16 * 7
    y1, y2 = 63 + 16 * 4, 63 + 16 * 6
    lab = build_labels((x1, y1, x2, y2), np.random.default_rng(1))
    ring = [lab.loc_weight[5, 3], lab.loc_weight[5, 7], lab.loc_weight[3, 5], lab.loc_weight[7, 5]]
    values = ring + [lab.loc_weight[5, 5]]
    # five cells are > 0.8 (the centre and the four 64s): int(5/4) = 1 of them is boosted to 1.5
    assert sum(v == 1.5 for v in values) == 1
    assert sum(v == 64.0 for v in ring) >= 3
    assert math.isclose(lab.loc_weight[5, 4], 0.5, rel_tol=1e-6)


def test_without_the_threshold_quirk_targets_stay_in_range():
    # the same box: the four threshold cells get 0 (the soft map's own boundary value), not d^2 = 64
    x1, x2 = 63 + 16 * 3, 63 + 16 * 7
    y1, y2 = 63 + 16 * 4, 63 + 16 * 6
    lab = build_labels((x1, y1, x2, y2), np.random.default_rng(1), threshold_quirk=False)
    assert [lab.loc_weight[5, 3], lab.loc_weight[5, 7], lab.loc_weight[3, 5], lab.loc_weight[7, 5]] == [0.0] * 4
    assert math.isclose(lab.loc_weight[5, 4], 0.5, rel_tol=1e-6)
    rng = np.random.default_rng(0)
    for i in range(300):  # any box: cls2 in [0, 1] (BCE bounded below), IoU weights <= the 1.5 boost
        cx, cy = rng.uniform(60, 227, 2)
        w, h = np.exp(rng.uniform(np.log(10), np.log(250), 2))
        lab = build_labels((cx - w / 2, cy - h / 2, cx + w / 2, cy + h / 2), np.random.default_rng(i), False)
        assert 0.0 <= lab.cls2.min() and lab.cls2.max() <= 1.0 and lab.loc_weight.max() <= 1.5


def test_negative_slice_start_wraps_at_border_quirk():
    # box from the left border: ix1 = 0, w//4 = 1 -> slice [-1:5] is empty, so no ignore band at all
    lab = build_labels((0, 111, 111, 175), np.random.default_rng(0))
    assert (lab.cls1 == -2).sum() == 0
    assert (lab.cls1 == 1).sum() > 0


def test_negatives_are_sampled_by_rng():
    a = build_labels((111, 111, 175, 175), np.random.default_rng(0)).cls1
    b = build_labels((111, 111, 175, 175), np.random.default_rng(0)).cls1
    c = build_labels((111, 111, 175, 175), np.random.default_rng(5)).cls1
    assert np.array_equal(a, b) and not np.array_equal(a, c)
