"""Two checks of a student tracker beside its teacher, for validation videos only: per-frame box IoU between
SGDViT's and NanoTrack's one-pass runs (teacher agreement), and the size drift on a static target (one frame
shown N times: a head that measures the object holds the box's size; one that echoes the crop's assumed size
lets it wander). Run: `python -m tracker.eval.agreement --checkpoint W --dataset DIR --sequence S ...`.
"""
from __future__ import annotations

import argparse
import json
import logging
import math
import sys
from collections.abc import Callable
from pathlib import Path

import cv2
import numpy as np

from tracker.baselines import NanoTracker
from tracker.eval.datasets import Sequence, load_dataset, select_named
from tracker.eval.metrics import score_sequence
from tracker.inference import SGDViTTracker
from tracker.types import BoxXYWH, Tracker, TrackerError

log = logging.getLogger(__name__)


def iou_xywh(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Row-wise IoU of (N, 4) x, y, w, h boxes; NaN rows give 0."""
    ax2, ay2, bx2, by2 = a[:, 0] + a[:, 2], a[:, 1] + a[:, 3], b[:, 0] + b[:, 2], b[:, 1] + b[:, 3]
    iw = np.clip(np.minimum(ax2, bx2) - np.maximum(a[:, 0], b[:, 0]), 0, None)
    ih = np.clip(np.minimum(ay2, by2) - np.maximum(a[:, 1], b[:, 1]), 0, None)
    inter = iw * ih
    union = a[:, 2] * a[:, 3] + b[:, 2] * b[:, 3] - inter
    with np.errstate(invalid="ignore", divide="ignore"):
        out = np.where(union > 0, inter / union, 0.0)
    return np.nan_to_num(out, nan=0.0)


def one_pass(tracker: Tracker, seq: Sequence) -> np.ndarray:
    """(N, 4) boxes of a one-pass run started on the first frame's ground truth (row 0 = that box)."""
    boxes = np.full((len(seq), 4), np.nan)
    boxes[0] = seq.gt[0]
    tracker.initialize(cv2.imread(str(seq.frames[0])), tuple(seq.gt[0]))
    for i, path in enumerate(seq.frames[1:], start=1):
        r = tracker.track(cv2.imread(str(path)))
        if r.box is not None:
            boxes[i] = (r.box.x, r.box.y, r.box.w, r.box.h)
    return boxes


def teacher_agreement(make_student: Callable[[], Tracker], sequences: list[Sequence],
                      make_teacher: Callable[[], Tracker] = NanoTracker) -> list[dict]:
    """Per sequence: mean per-frame IoU of the student's boxes with the teacher's, and both success AUCs."""
    rows = []
    for seq in sequences:
        teacher = one_pass(make_teacher(), seq)
        student = one_pass(make_student(), seq)
        rows.append({"sequence": seq.name, "frames": len(seq),
                     "agreement_iou": float(iou_xywh(student[1:], teacher[1:]).mean()),
                     "student_auc": score_sequence(seq.gt, student).success_auc,
                     "teacher_auc": score_sequence(seq.gt, teacher).success_auc})
        log.info("%s: agreement %.3f, student AUC %.3f, teacher AUC %.3f", seq.name, rows[-1]["agreement_iou"],
                 rows[-1]["student_auc"], rows[-1]["teacher_auc"])
    return rows


def static_size_drift(tracker: Tracker, frame: np.ndarray, box: BoxXYWH | tuple[float, ...],
                      frames: int = 300) -> np.ndarray:
    """sqrt(w h) of the tracked box over `frames` repeats of one frame, divided by the start box's."""
    box = BoxXYWH(*box) if not isinstance(box, BoxXYWH) else box
    tracker.initialize(frame, box)
    start = math.sqrt(box.w * box.h)
    sizes = []
    for _ in range(frames):
        r = tracker.track(frame)
        if r.box is None:
            raise TrackerError("static_size_drift: the tracker gave no box on a static frame")
        sizes.append(math.sqrt(r.box.w * r.box.h) / start)
    return np.asarray(sizes)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m tracker.eval.agreement", description=__doc__.split("\n")[0])
    p.add_argument("--checkpoint", action="append", default=[], help="SGDViT weights (.safetensors or .pt); "
                   "repeatable; none = the shipped default")
    p.add_argument("--dataset", required=True, help="validation videos (a corpus or OTB-style folder)")
    p.add_argument("--sequence", action="append", default=[], help="only these sequences (repeatable)")
    p.add_argument("--static-frames", type=int, default=300, help="repeats of frame 1 for the size-drift check")
    p.add_argument("--json", default=None)
    args = p.parse_args(sys.argv[1:] if argv is None else argv)
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(levelname)s %(name)s: %(message)s")
    try:
        sequences = list(load_dataset(Path(args.dataset)))
        if args.sequence:
            sequences = select_named(sequences, args.sequence, f"--sequence ({args.dataset})")
        results = []
        for ck in args.checkpoint or [None]:
            rows = teacher_agreement(lambda ck=ck: SGDViTTracker(checkpoint=ck), sequences)
            for row, seq in zip(rows, sequences):
                drift = static_size_drift(SGDViTTracker(checkpoint=ck), cv2.imread(str(seq.frames[0])),
                                          tuple(seq.gt[0]), args.static_frames)
                row["static_size_final"] = float(drift[-1])
                row["static_size_max_dev"] = float(np.abs(drift - 1).max())
            results.append({"checkpoint": ck or "shipped default", "rows": rows})
            print(f"{ck or 'shipped default'}:")
            print(f"  {'sequence':28s} {'agree IoU':>9} {'AUC':>6} {'teacher':>7} {'size@N':>7} {'max dev':>7}")
            for r in rows:
                print(f"  {r['sequence']:28s} {r['agreement_iou']:9.3f} {r['student_auc']:6.3f} "
                      f"{r['teacher_auc']:7.3f} {r['static_size_final']:7.3f} {r['static_size_max_dev']:7.3f}")
            mean = {k: float(np.mean([r[k] for r in rows])) for k in ("agreement_iou", "student_auc", "teacher_auc",
                                                                      "static_size_max_dev")}
            print(f"  {'mean':28s} {mean['agreement_iou']:9.3f} {mean['student_auc']:6.3f} "
                  f"{mean['teacher_auc']:7.3f} {'':7s} {mean['static_size_max_dev']:7.3f}")
            results[-1]["mean"] = mean
    except TrackerError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    if args.json:
        Path(args.json).write_text(json.dumps(results, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
