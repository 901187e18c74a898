"""The lost-target analysis helpers: the background-patch init box and the target occluder."""

from __future__ import annotations

import numpy as np

from tracker.eval.lost_target import _occlude, wrong_box
from tracker.eval.metrics import iou


def test_wrong_box_keeps_size_and_avoids_the_target():
    gt = np.array([100.0, 50.0, 40.0, 80.0])
    box = wrong_box(gt, (640, 360))
    assert box[2:] == (40.0, 80.0)
    assert iou(gt[None], np.array([box]))[0] == 0.0
    assert 0 <= box[0] <= 600 and 0 <= box[1] <= 280


def test_wrong_box_for_a_big_central_target_still_lies_in_the_frame():
    gt = np.array([250.0, 100.0, 140.0, 160.0])
    x, y, w, h = wrong_box(gt, (640, 360))
    assert 0 <= x and x + w <= 640 and 0 <= y and y + h <= 360


def test_occlude_fills_the_grown_box_with_the_mean_colour():
    frame = np.zeros((50, 50, 3), np.uint8)
    frame[:, :25] = 200
    out = _occlude(frame, np.array([20.0, 20.0, 10.0, 10.0]))
    assert (out[25, 25] == 100).all() and (out[0, 0] == 200).all() and out is not frame
    assert _occlude(frame, np.array([np.nan] * 4)) is frame
