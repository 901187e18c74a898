"""Baseline trackers behind the project's Tracker protocol (OpenCV NanoTrack and MIL), and `make_tracker`.

`make_tracker("sgdvit" | "nano" | "mil", **kwargs)` is how the app and the evaluation toolkit build any tracker.
"""

from __future__ import annotations

import logging
import os
from pathlib import Path

import cv2
import numpy as np

from tracker.types import BoxXYWH, Tracker, TrackerError, TrackResult
from tracker.validation import check_box, check_frame
from tracker.warmup import exercise

logger = logging.getLogger(__name__)

NANO_MODEL_ENV = "FOLLOWME_NANO_MODEL"  # env var naming the NanoTrack model folder
NANO_BACKBONE_FILE = "nanotrack_backbone_sim.onnx"
NANO_HEAD_FILE = "nanotrack_head_sim.onnx"
# NanoTrack v2 ships with the package (Apache-2.0, weights/nanotrack_v2/NOTICE.md): the folder used when none is named
SHIPPED_NANO_MODEL_DIR = Path(__file__).resolve().parent / "weights" / "nanotrack_v2"
TRACKER_NAMES = ("sgdvit", "nano", "mil")


def _int_rect(box: BoxXYWH, frame_hw: tuple[int, int]) -> tuple[int, int, int, int]:
    """OpenCV trackers take an integer rect; keep it at least 1 px."""
    x, y = round(box.x), round(box.y)
    w, h = max(1, round(box.w)), max(1, round(box.h))
    return x, y, w, h


class _OpenCVTracker:
    """Common frame/box checking and frame counting for the OpenCV trackers."""

    name = "opencv"

    def __init__(self) -> None:
        self._impl: cv2.Tracker | None = None
        self._frame_hw: tuple[int, int] | None = None
        self._frame_index = 0

    def _create(self) -> cv2.Tracker:  # pragma: no cover - overridden
        raise NotImplementedError

    def _score(self, ok: bool) -> float:  # pragma: no cover - overridden
        raise NotImplementedError

    def initialize(
        self, frame_bgr: np.ndarray, box_xywh: BoxXYWH | tuple[float, float, float, float]
    ) -> None:
        frame = check_frame(frame_bgr)
        box = check_box(box_xywh, frame.shape[:2])
        self._impl = self._create()
        self._impl.init(frame, _int_rect(box, frame.shape[:2]))
        self._frame_hw = frame.shape[:2]
        self._frame_index = 0

    def warm_up(self, frame_hw: tuple[int, int], tracks: int = 3) -> None:
        """initialize and `tracks` steps on a throwaway frame (tracker/warmup.py), then forget it."""
        exercise(self, frame_hw, tracks)
        self._impl, self._frame_hw, self._frame_index = None, None, 0

    def track(self, frame_bgr: np.ndarray, timestamp_s: float | None = None) -> TrackResult:
        if self._impl is None or self._frame_hw is None:
            raise TrackerError(f"{self.name}: track() called before initialize()")
        frame = check_frame(frame_bgr, self._frame_hw)
        self._frame_index += 1
        ok, rect = self._impl.update(frame)
        values = [float(v) for v in rect]
        score = self._score(bool(ok))
        if not np.all(np.isfinite(values)) or values[2] <= 0 or values[3] <= 0:
            return TrackResult(
                None, score, self._frame_index, timestamp_s, ok=False, reason="no box from OpenCV"
            )
        return TrackResult(BoxXYWH(*values), score, self._frame_index, timestamp_s)


def resolve_nano_model_dir(model_dir: str | os.PathLike[str] | None = None) -> Path:
    """The NanoTrack model folder: the argument, else $FOLLOWME_NANO_MODEL, else the shipped NanoTrack v2
    (SHIPPED_NANO_MODEL_DIR); both files must exist."""
    if model_dir is None:
        model_dir = os.environ.get(NANO_MODEL_ENV) or None
    folder = Path(model_dir) if model_dir else SHIPPED_NANO_MODEL_DIR
    for fname in (NANO_BACKBONE_FILE, NANO_HEAD_FILE):
        if not (folder / fname).is_file():
            raise TrackerError(f"NanoTrack model file missing: {folder / fname}; the folder must hold "
                               f"{NANO_BACKBONE_FILE} and {NANO_HEAD_FILE}")
    return folder


class NanoTracker(_OpenCVTracker):
    """OpenCV's `cv2.TrackerNano` (NanoTrack v2 ONNX backbone + head).

    score: NanoTrack's classification confidence of the chosen box, in [0, 1].
    """

    name = "nano"

    def __init__(self, model_dir: str | os.PathLike[str] | None = None) -> None:
        super().__init__()
        folder = resolve_nano_model_dir(model_dir)
        self._params = cv2.TrackerNano_Params()
        self._params.backbone = str(folder / NANO_BACKBONE_FILE)
        self._params.neckhead = str(folder / NANO_HEAD_FILE)
        self.model_dir = folder

    def _create(self) -> cv2.Tracker:
        # OpenCV 5's DNN engine warns "setPreferableTarget: Targets are not supported by the new graph engine" for
        # each of the two networks on every create (a note about its CPU-only graph engine, nothing to act on):
        # quiet for the create only, then back to the level the process had
        level = cv2.utils.logging.getLogLevel()
        cv2.utils.logging.setLogLevel(min(level, cv2.utils.logging.LOG_LEVEL_ERROR))
        try:
            return cv2.TrackerNano_create(self._params)
        except cv2.error as exc:
            raise TrackerError(f"cannot load NanoTrack from {self.model_dir}: {exc}") from exc
        finally:
            cv2.utils.logging.setLogLevel(level)

    def _score(self, ok: bool) -> float:
        assert self._impl is not None
        return float(self._impl.getTrackingScore())


class MILTracker(_OpenCVTracker):
    """OpenCV's `cv2.TrackerMIL` (classical, no model file).

    score: 1.0 when OpenCV reports the target found, 0.0 otherwise (MIL has no graded confidence).
    MIL samples at random; the RNG is seeded on initialize so runs are repeatable.
    """

    name = "mil"

    def __init__(self, seed: int = 0) -> None:
        super().__init__()
        self.seed = seed

    def _create(self) -> cv2.Tracker:
        cv2.setRNGSeed(self.seed)
        return cv2.TrackerMIL_create()

    def _score(self, ok: bool) -> float:
        return 1.0 if ok else 0.0


def make_tracker(name: str, **kwargs: object) -> Tracker:
    """Build a tracker by name.

    - "sgdvit": kwargs go to `tracker.inference.SGDViTTracker` (checkpoint, device, precision, hyper-parameters).
    - "nano": `model_dir` (or alias `nano_model_dir`), else $FOLLOWME_NANO_MODEL, else the shipped NanoTrack v2.
    - "mil": optional `seed`.
    """
    key = name.lower()
    if key == "sgdvit":
        from tracker.inference import SGDViTTracker

        return SGDViTTracker(**kwargs)  # type: ignore[arg-type]
    if key == "nano":
        model_dir = kwargs.pop("model_dir", None) or kwargs.pop("nano_model_dir", None)
        if kwargs:
            raise TrackerError(f"nano tracker: unknown options {sorted(kwargs)}; allowed: model_dir")
        return NanoTracker(model_dir)  # type: ignore[arg-type]
    if key == "mil":
        seed = kwargs.pop("seed", 0)
        if kwargs:
            raise TrackerError(f"mil tracker: unknown options {sorted(kwargs)}; allowed: seed")
        return MILTracker(int(seed))  # type: ignore[arg-type]
    raise TrackerError(f"unknown tracker {name!r}; choose one of {', '.join(TRACKER_NAMES)}")
