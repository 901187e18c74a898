"""The synthetic world's ground truth as a tracker (app/eval_oracle.py, evaluation only)."""
from __future__ import annotations

import numpy as np

from app.eval_oracle import OracleTracker
from tracker.types import BoxXYWH


def test_the_oracle_reports_the_truth_it_was_shown_and_nothing_when_the_target_is_hidden() -> None:
    oracle = OracleTracker()
    frame = np.zeros((10, 10, 3), np.uint8)
    oracle.initialize(frame, (1, 1, 4, 4))
    oracle.observe_truth({"box": [2.0, 3.0, 4.0, 5.0]})
    seen = oracle.track(frame, 0.5)
    assert seen.box == BoxXYWH(2.0, 3.0, 4.0, 5.0) and seen.score == 1.0 and seen.frame_index == 1
    oracle.observe_truth({"box": None})
    hidden = oracle.track(frame, 0.6)
    assert hidden.box is None and hidden.ok and hidden.reason == "target not visible"
    oracle.observe_truth(None)
    assert oracle.track(frame).box is None
