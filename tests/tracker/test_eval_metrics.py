"""Hand-computed cases for the OPE metrics, including the toolkit's invalid-ground-truth conventions."""

from __future__ import annotations

import numpy as np
import pytest

from tracker.eval.metrics import (
    PRECISION_THRESHOLDS_PX,
    SUCCESS_THRESHOLDS,
    aggregate,
    centers,
    iou,
    norm_precision_curve,
    precision_curve,
    score_sequence,
    success_curve,
)


def test_threshold_grids_match_toolkit():
    assert (
        len(SUCCESS_THRESHOLDS) == 21
        and SUCCESS_THRESHOLDS[0] == 0
        and SUCCESS_THRESHOLDS[-1] == pytest.approx(1.0)
    )
    assert len(PRECISION_THRESHOLDS_PX) == 51 and PRECISION_THRESHOLDS_PX[20] == 20


def test_iou_hand_cases():
    gt = np.array([[0, 0, 10, 10], [0, 0, 10, 10], [0, 0, 10, 10], [0, 0, 10, 10]], float)
    pred = np.array([[0, 0, 10, 10], [5, 0, 10, 10], [20, 20, 5, 5], [0, 0, 5, 10]], float)
    # identical; half-shifted: inter 50, union 150; disjoint; contained half
    np.testing.assert_allclose(iou(gt, pred), [1.0, 1 / 3, 0.0, 0.5])


def test_centers_use_w_minus_one_convention():
    np.testing.assert_allclose(centers(np.array([[10, 20, 5, 7]], float)), [[12.0, 23.0]])


def test_success_curve_and_auc_hand_case():
    gt = np.array([[0, 0, 10, 10]] * 2, float)
    pred = np.array([[0, 0, 10, 10], [5, 0, 10, 10]], float)  # IoU 1 and 1/3
    curve = success_curve(gt, pred)
    # IoU > t: frame 1 hits for t < 1 (strict >, so not at t = 1.0); frame 2 for t < 1/3 (t = 0..0.30 -> 7 thresholds)
    expected = np.array([int(1.0 > t) + int(1 / 3 > t) for t in SUCCESS_THRESHOLDS]) / 2
    np.testing.assert_allclose(curve, expected)
    assert score_sequence(gt, pred).success_auc == pytest.approx((20 + 7) / 21 / 2)


def test_precision_curve_hand_case():
    gt = np.array([[0, 0, 10, 10]] * 2, float)
    pred = np.array([[3, 4, 10, 10], [30, 40, 10, 10]], float)  # centre errors 5 and 50
    curve = precision_curve(gt, pred)
    assert curve[4] == 0.0 and curve[5] == 0.5 and curve[49] == 0.5 and curve[50] == 1.0
    assert score_sequence(gt, pred).precision_20px == 0.5


def test_invalid_gt_is_failure_for_success_and_hit_for_precision():
    gt = np.array([[0, 0, 10, 10], [np.nan] * 4, [0, 0, 0, 0]], float)
    pred = np.array([[0, 0, 10, 10], [500, 500, 10, 10], [500, 500, 10, 10]], float)
    s = success_curve(gt, pred)
    # Only frame 1 can succeed; denominator is all 3 frames.
    assert s[0] == pytest.approx(1 / 3)
    p = precision_curve(gt, pred)
    # Frame 2 (NaN centre) is masked -> hit; frame 3 has centre (-0.5, -0.5), not > 0 -> masked -> hit.
    assert p[0] == pytest.approx(1.0)


def test_gt_centre_on_zero_is_masked_like_the_toolkit():
    # w = 1 at x = 0 gives centre x = 0, which the toolkit's `> 0` mask treats as invalid (a hit)
    gt = np.array([[0, 5, 1, 10]], float)
    pred = np.array([[300, 300, 10, 10]], float)
    assert precision_curve(gt, pred)[0] == 1.0
    assert success_curve(gt, pred)[0] == 0.0


def test_failed_prediction_frames_are_misses():
    gt = np.array([[0, 0, 10, 10]] * 2, float)
    pred = np.array([[0, 0, 10, 10], [np.nan] * 4], float)
    assert precision_curve(gt, pred)[50] == 0.5
    assert success_curve(gt, pred)[0] == 0.5
    assert norm_precision_curve(gt, pred)[50] == 0.5


def test_norm_precision_divides_by_gt_size():
    gt = np.array([[0, 0, 100, 50]], float)
    pred = np.array([[10, 0, 100, 50]], float)  # dx = 10 px -> 0.10 of w
    curve = norm_precision_curve(gt, pred)
    assert curve[9] == 0.0 and curve[10] == 1.0


def test_aggregate_weights_sequences_equally():
    a = score_sequence(np.array([[0, 0, 10, 10]], float), np.array([[0, 0, 10, 10]], float))
    b = score_sequence(np.array([[0, 0, 10, 10]] * 3, float), np.array([[90, 90, 10, 10]] * 3, float))
    agg = aggregate([a, b])
    assert agg.precision_20px == pytest.approx(0.5)
    assert agg.success_auc == pytest.approx((a.success_auc + b.success_auc) / 2)


def test_length_mismatch_is_an_error():
    with pytest.raises(ValueError, match="2 boxes but ground truth has 3"):
        success_curve(np.zeros((3, 4)), np.zeros((2, 4)))
