"""How a tracker's score behaves when it is not on the target: correct init, init on a background patch, and
the target hidden (filled with the mean colour) after a few frames.

`python -m tracker.eval.lost_target --dataset DIR --tracker nano [--checkpoint FILE]` prints score statistics per
condition and sequence, plus the fraction of frames whose box overlaps the true target.
"""

from __future__ import annotations

import argparse
import json
import logging
import sys
from pathlib import Path

import cv2
import numpy as np

from tracker.eval.datasets import DatasetError, Sequence, load_dataset
from tracker.eval.metrics import iou
from tracker.eval.runner import TrackerSpec, run_sequence
from tracker.types import TrackerError

logger = logging.getLogger(__name__)


def wrong_box(gt_box: np.ndarray, frame_wh: tuple[int, int]) -> tuple[float, float, float, float]:
    """A box of the target's size that does not overlap it: the mirror image across the frame centre,
    else the frame corner farthest from the target."""
    x, y, w, h = (float(v) for v in gt_box)
    width, height = frame_wh
    w, h = min(w, width / 2), min(h, height / 2)
    cands = [
        (width - x - w, height - y - h),
        (0.0, 0.0),
        (width - w, 0.0),
        (0.0, height - h),
        (width - w, height - h),
    ]
    gt = np.array([gt_box], float)
    best = None
    for cx, cy in cands:
        cx, cy = float(np.clip(cx, 0, width - w)), float(np.clip(cy, 0, height - h))
        overlap = float(iou(gt, np.array([[cx, cy, w, h]]))[0])
        dist = np.hypot(cx + w / 2 - (x + w / 2), cy + h / 2 - (y + h / 2))
        key = (overlap, -dist)
        if best is None or key < best[0]:
            best = (key, (cx, cy, w, h))
    assert best is not None
    return best[1]


def _stats(scores: np.ndarray) -> dict[str, float]:
    s = scores[np.isfinite(scores)]
    if s.size == 0:
        return {"median": float("nan"), "p10": float("nan"), "p90": float("nan"), "mean": float("nan")}
    return {
        "median": round(float(np.median(s)), 4),
        "p10": round(float(np.percentile(s, 10)), 4),
        "p90": round(float(np.percentile(s, 90)), 4),
        "mean": round(float(np.mean(s)), 4),
    }


def _occlude(frame: np.ndarray, box: np.ndarray, grow: float = 1.3) -> np.ndarray:
    """Hide the target: fill its GT box, grown by `grow`, with the frame's mean colour."""
    if not np.all(np.isfinite(box)) or box[2] <= 0 or box[3] <= 0:
        return frame
    x, y, w, h = box
    cx, cy = x + w / 2, y + h / 2
    w, h = w * grow, h * grow
    x0, y0 = max(0, int(cx - w / 2)), max(0, int(cy - h / 2))
    x1, y1 = min(frame.shape[1], int(np.ceil(cx + w / 2))), min(frame.shape[0], int(np.ceil(cy + h / 2)))
    out = frame.copy()
    out[y0:y1, x0:x1] = frame.reshape(-1, 3).mean(axis=0).astype(np.uint8)
    return out


def _occluded_scores(spec: TrackerSpec, seq: Sequence, from_index: int) -> np.ndarray:
    tracker = spec.build()
    scores = []
    for i, path in enumerate(seq.frames):
        frame = cv2.imread(str(path), cv2.IMREAD_COLOR)
        if frame is None:
            raise TrackerError(f"cannot read image {path}")
        if i == 0:
            tracker.initialize(frame, seq.init_box)
            continue
        if i >= from_index:
            frame = _occlude(frame, seq.gt[i])
        result = tracker.track(frame)
        if i >= from_index:
            scores.append(result.score)
    return np.asarray(scores, float)


def analyse(spec: TrackerSpec, seq: Sequence, occlude_from: int = 10) -> dict:
    """Score statistics on one sequence for: the correct init, an init on a background patch, and the correct
    init with the target hidden (filled with the mean colour) from frame `occlude_from` on."""
    first = cv2.imread(str(seq.frames[0]), cv2.IMREAD_COLOR)
    if first is None:
        raise TrackerError(f"cannot read image {seq.frames[0]}")
    good = run_sequence(spec.build(), seq)
    box = wrong_box(seq.gt[0], (first.shape[1], first.shape[0]))
    gt_wrong = seq.gt.copy()
    gt_wrong[0] = box
    wrong_seq = Sequence(seq.name + "#wrong", seq.frames, gt_wrong, seq.attributes)
    bad = run_sequence(spec.build(), wrong_seq)
    on_target = iou(seq.gt[1:], np.nan_to_num(bad.boxes[1:], nan=-1e6)) > 0
    good_on = iou(seq.gt[1:], np.nan_to_num(good.boxes[1:], nan=-1e6)) > 0
    hidden = _occluded_scores(spec, seq, occlude_from)
    return {
        "correct_init": {
            **_stats(good.scores),
            "frames_overlapping_target": round(float(np.mean(good_on)), 3),
        },
        "wrong_init": {
            **_stats(bad.scores),
            "init_box": [round(v, 1) for v in box],
            "frames_overlapping_target": round(float(np.mean(on_target)), 3),
        },
        "target_hidden": {**_stats(hidden), "from_frame": occlude_from + 1},
        "correct_init_same_frames": _stats(good.scores[occlude_from:]),
    }


def main(argv: list[str]) -> int:
    p = argparse.ArgumentParser(
        prog="python -m tracker.eval.lost_target", description=__doc__.splitlines()[0]
    )
    p.add_argument("--dataset", required=True, type=Path)
    p.add_argument("--tracker", action="append", choices=("sgdvit", "nano", "mil"))
    p.add_argument("--checkpoint", type=Path)
    p.add_argument("--precision", default="bf16", choices=("bf16", "fp32"))
    p.add_argument("--nano-model", type=Path)
    p.add_argument("--json", type=Path, help="also write the table here")
    args = p.parse_args(argv)
    from tracker.bench_tracker import passive_omp_wait

    passive_omp_wait()
    specs = []
    for name in dict.fromkeys(args.tracker or ["sgdvit"]):
        kw: dict = {}
        if name == "sgdvit":
            kw = {"precision": args.precision}
            if args.checkpoint:
                kw["checkpoint"] = str(args.checkpoint)
        elif name == "nano" and args.nano_model:
            kw = {"model_dir": str(args.nano_model)}
        specs.append(TrackerSpec(name, kw))
    try:
        sequences = load_dataset(args.dataset)
        table = {s.name: {seq.name: analyse(s, seq) for seq in sequences} for s in specs}
    except (DatasetError, TrackerError) as exc:
        print(f"lost_target: {exc}", file=sys.stderr)
        return 1
    text = json.dumps(table, indent=2)
    if args.json:
        args.json.write_text(text + "\n")
    print(
        f"{'tracker':<8} {'sequence':<26} {'condition':<14} {'median':>7} {'p10':>7} {'p90':>7} {'on-target':>9}"
    )
    for tname, seqs in table.items():
        for sname, r in seqs.items():
            for kind in ("correct_init", "wrong_init", "target_hidden"):
                s = r[kind]
                on = s.get("frames_overlapping_target")
                print(
                    f"{tname:<8} {sname:<26} {kind:<14} {s['median']:>7.3f} {s['p10']:>7.3f} "
                    f"{s['p90']:>7.3f} {'-' if on is None else f'{on:.3f}':>9}"
                )
    return 0


if __name__ == "__main__":  # pragma: no cover
    logging.basicConfig(level=logging.INFO)
    sys.exit(main(sys.argv[1:]))
