"""One-pass-evaluation (OPE) metrics with the pysot / SGDViT toolkit conventions.

Success (IoU) curve over 21 thresholds and its AUC, centre-error precision curve 0..50 px (reported at 20 px),
normalised precision 0..0.5 (reported at 0.2). Invalid ground truth follows the toolkit:
- success masks frames whose GT w or h is not > 0 (e.g. NaN); a masked frame counts as a *failure*;
- precision masks frames whose GT centre is not > 0 in both coordinates; a masked frame counts as a *hit*
  (the toolkit gives it distance -1, which is below every threshold);
- the denominator is always the number of frames.
A predicted box that is not finite (a tracker's failed frame, written as NaN) is a miss for every metric.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

SUCCESS_THRESHOLDS = np.arange(0, 1.05, 0.05)  # 21 IoU thresholds 0, 0.05, ..., 1.0
PRECISION_THRESHOLDS_PX = np.arange(0, 51, 1).astype(np.float64)  # centre-error thresholds 0..50 px
NORM_PRECISION_THRESHOLDS = np.arange(0, 51, 1) / 100.0  # normalised centre-error thresholds 0..0.5
PRECISION_REPORT_PX = 20  # reported precision: at 20 px
NORM_PRECISION_REPORT = 20  # index into NORM_PRECISION_THRESHOLDS: 0.20


def _as_boxes(boxes: np.ndarray, what: str) -> np.ndarray:
    arr = np.asarray(boxes, dtype=np.float64)
    if arr.ndim != 2 or arr.shape[1] != 4:
        raise ValueError(f"{what} must be an (N, 4) array of x,y,w,h; got shape {arr.shape}")
    return arr


def _align(gt: np.ndarray, pred: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    gt = _as_boxes(gt, "ground truth")
    pred = _as_boxes(pred, "prediction")
    if len(pred) != len(gt):
        raise ValueError(f"prediction has {len(pred)} boxes but ground truth has {len(gt)} frames")
    return gt, pred


def iou(gt: np.ndarray, pred: np.ndarray) -> np.ndarray:
    """Per-frame IoU in [0, 1] of x,y,w,h boxes (pysot's overlap_ratio: no +1 pixel convention)."""
    gt, pred = _align(gt, pred)
    with np.errstate(invalid="ignore", divide="ignore"):
        left = np.maximum(gt[:, 0], pred[:, 0])
        right = np.minimum(gt[:, 0] + gt[:, 2], pred[:, 0] + pred[:, 2])
        top = np.maximum(gt[:, 1], pred[:, 1])
        bottom = np.minimum(gt[:, 1] + gt[:, 3], pred[:, 1] + pred[:, 3])
        inter = np.maximum(0.0, right - left) * np.maximum(0.0, bottom - top)
        union = gt[:, 2] * gt[:, 3] + pred[:, 2] * pred[:, 3] - inter
        out = np.clip(inter / union, 0.0, 1.0)
    return np.where(np.isfinite(out), out, 0.0)


def centers(boxes: np.ndarray) -> np.ndarray:
    """Box centres with the toolkit's convention x + (w - 1) / 2."""
    boxes = _as_boxes(boxes, "boxes")
    return np.stack([boxes[:, 0] + (boxes[:, 2] - 1) / 2.0, boxes[:, 1] + (boxes[:, 3] - 1) / 2.0], axis=1)


def success_curve(gt: np.ndarray, pred: np.ndarray) -> np.ndarray:
    """Fraction of frames with IoU > t for each of the 21 thresholds; invalid-GT frames count as failures."""
    gt, pred = _align(gt, pred)
    n = len(gt)
    if n == 0:
        return np.zeros(len(SUCCESS_THRESHOLDS))
    overlap = np.full(n, -1.0)
    with np.errstate(invalid="ignore"):
        mask = np.all(gt[:, 2:] > 0, axis=1)
    overlap[mask] = iou(gt[mask], pred[mask])
    return np.array([np.sum(overlap > t) / n for t in SUCCESS_THRESHOLDS])


def _error_curve(gt_c: np.ndarray, pred_c: np.ndarray, thresholds: np.ndarray) -> np.ndarray:
    n = len(gt_c)
    if n == 0:
        return np.zeros(len(thresholds))
    dist = np.full(n, -1.0)
    with np.errstate(invalid="ignore"):
        mask = np.all(gt_c > 0, axis=1)
    d = np.sqrt(np.sum((gt_c[mask] - pred_c[mask]) ** 2, axis=1))
    dist[mask] = np.where(np.isfinite(d), d, np.inf)  # a failed (NaN) prediction never hits
    return np.array([np.sum(dist <= t) / n for t in thresholds])


def precision_curve(gt: np.ndarray, pred: np.ndarray) -> np.ndarray:
    """Fraction of frames with centre error <= t px, t = 0..50; invalid-GT frames count as hits."""
    gt, pred = _align(gt, pred)
    return _error_curve(centers(gt), centers(pred), PRECISION_THRESHOLDS_PX)


def norm_precision_curve(gt: np.ndarray, pred: np.ndarray) -> np.ndarray:
    """Centre error divided by the GT w,h (both centres normalised), thresholds 0..0.5."""
    gt, pred = _align(gt, pred)
    wh = gt[:, 2:4] + 1e-16
    with np.errstate(invalid="ignore", divide="ignore"):
        return _error_curve(centers(gt) / wh, centers(pred) / wh, NORM_PRECISION_THRESHOLDS)


class _ReportedNumbers:
    """The three numbers the papers report, read off the curves of a subclass."""

    success: np.ndarray
    precision: np.ndarray
    norm_precision: np.ndarray

    @property
    def success_auc(self) -> float:
        return float(np.mean(self.success))

    @property
    def precision_20px(self) -> float:
        return float(self.precision[PRECISION_REPORT_PX])

    @property
    def norm_precision_020(self) -> float:
        return float(self.norm_precision[NORM_PRECISION_REPORT])


@dataclass(frozen=True)
class SequenceScores(_ReportedNumbers):
    """All OPE curves of one tracker on one sequence, plus the three reported numbers."""

    success: np.ndarray  # (21,) success rate per IoU threshold
    precision: np.ndarray  # (51,) precision per px threshold
    norm_precision: np.ndarray  # (51,) normalised precision per threshold


def score_sequence(gt: np.ndarray, pred: np.ndarray) -> SequenceScores:
    """Every OPE curve of one sequence."""
    return SequenceScores(success_curve(gt, pred), precision_curve(gt, pred), norm_precision_curve(gt, pred))


@dataclass(frozen=True)
class AggregateScores(_ReportedNumbers):
    """Curves averaged over sequences (each sequence weighs the same, as in the toolkit)."""

    success: np.ndarray
    precision: np.ndarray
    norm_precision: np.ndarray
    n_sequences: int


def aggregate(scores: list[SequenceScores]) -> AggregateScores:
    """Mean curves over sequences. The toolkit averages per-sequence AUCs; the mean of the mean curve is equal."""
    if not scores:
        raise ValueError("cannot aggregate zero sequences")
    return AggregateScores(
        success=np.mean([s.success for s in scores], axis=0),
        precision=np.mean([s.precision for s in scores], axis=0),
        norm_precision=np.mean([s.norm_precision for s in scores], axis=0),
        n_sequences=len(scores),
    )
