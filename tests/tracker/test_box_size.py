"""A static target's box keeps its size: one frame shown 300 times, the shipped SGDViT's box should stay within
10 % of its start (synthetic and real footage). Met on three of the four cases by the weights shipped today: the
log-size term took the worst held-back case from 3.17x to 0.82x, and the first-frame size calibration
(`size_calibration`, docs/training.md § The box's size) to 0.89x. That last one, UAVDT_S0601, is still a strict
xfail that names the drift measured; a fix turns it into a failure (XPASS), and then the mark goes."""
from __future__ import annotations

import cv2
import numpy as np
import pytest

from tracker.eval.agreement import static_size_drift
from tracker.inference import SGDViTTracker
from tracker.synthetic import synthetic_sequence

FRAMES = 300
TOLERANCE = 0.10
HEAD_ECHO = "the regression head echoes the crop's assumed size (issue 25, not met): measured "


def _check(frame: np.ndarray, box: tuple[float, ...]) -> None:
    drift = static_size_drift(SGDViTTracker(), frame, box, FRAMES)
    assert np.abs(drift - 1).max() <= TOLERANCE, f"size went to {drift.min():.2f}-{drift.max():.2f}x"


@pytest.mark.slow
@pytest.mark.parametrize("seed", [3, 11])  # 1.00-1.02x and 0.92-0.99x (1.02-1.13x / 0.86-0.99x uncalibrated)
def test_static_synthetic_target_keeps_its_size(seed):
    frames, gt = synthetic_sequence(seed, 1)
    _check(frames[0], tuple(gt[0]))


def _first_frame(video) -> np.ndarray:
    cap = cv2.VideoCapture(str(video))
    ok, frame = cap.read()
    cap.release()
    assert ok, f"cannot decode {video}"
    return frame


@pytest.mark.slow
@pytest.mark.shared
@pytest.mark.parametrize("name", [  # held-back validation videos
    "UAV123_10fps_car14",  # 0.99-1.00x (0.95-0.99x uncalibrated)
    pytest.param("UAVDT_S0601", marks=pytest.mark.xfail(strict=True, reason=HEAD_ECHO + "0.89-0.99x (0.82-0.99x "
                                                        "uncalibrated, 1.00-3.17x before the log-size term)")),
])
def test_static_real_target_keeps_its_size(shared, name):
    folder = shared(f"data/corpus/{name}")
    box = tuple(float(v) for v in (folder / "groundtruth_rect.txt").read_text().splitlines()[0].split(","))
    _check(_first_frame(folder / "video.mp4"), box)
