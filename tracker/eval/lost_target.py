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

from tracker.bench_tracker import passive_omp_wait
from tracker.eval.cli import parse_params
from tracker.eval.datasets import DatasetError, Sequence, load_dataset, select_named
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
    return _occluded_signals(spec, seq, from_index)[0]


def _occluded_signals(spec: TrackerSpec, seq: Sequence, from_index: int) -> tuple[np.ndarray, np.ndarray]:
    """(scores, verifications) of the frames from `from_index` on, with the target hidden in them."""
    tracker = spec.build()
    scores, verifications = [], []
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
            verifications.append(result.verification)
    return np.asarray(scores, float), np.asarray(verifications, float)


# -- can the signal tell on-target frames from lost ones? ---------------------------------------------------------
ON_TARGET_IOU = 0.5  # a frame whose box has IoU >= this with the ground truth is on the target
OFF_TARGET_IOU = 0.1  # below this (or with the target hidden) it is not; frames in between are left out


def roc_auc(positive: np.ndarray, negative: np.ndarray) -> float:
    """Area under the ROC curve (probability that a positive outscores a negative, ties half); NaN dropped."""
    pos = np.asarray(positive, float)
    neg = np.asarray(negative, float)
    pos, neg = pos[np.isfinite(pos)], neg[np.isfinite(neg)]
    if pos.size == 0 or neg.size == 0:
        return float("nan")
    values = np.concatenate([pos, neg])
    order = np.argsort(values, kind="mergesort")
    ranks = np.empty(values.size)
    sorted_vals = values[order]
    # average ranks over ties
    i = 0
    while i < values.size:
        j = i
        while j + 1 < values.size and sorted_vals[j + 1] == sorted_vals[i]:
            j += 1
        ranks[order[i:j + 1]] = 0.5 * (i + j) + 1.0
        i = j + 1
    u = ranks[: pos.size].sum() - pos.size * (pos.size + 1) / 2.0
    return float(u / (pos.size * neg.size))


def combined_signal(score: np.ndarray, verification: np.ndarray) -> np.ndarray:
    """The tracker's score gated by the template check: score * clip(verification, 0, 1); the score alone where
    the tracker has no verification."""
    score = np.asarray(score, float)
    verification = np.asarray(verification, float)
    gate = np.where(np.isfinite(verification), np.clip(verification, 0.0, 1.0), 1.0)
    return score * gate


def signal_frames(spec: TrackerSpec, seq: Sequence, occlude_from: int = 10) -> dict[str, np.ndarray]:
    """Per-frame signals with on/off-target labels from two runs: the correct init (labelled by IoU with the
    ground truth) and the same init with the target hidden from frame `occlude_from` on (all off-target).

    Returns {"score", "verification", "label"} where label is 1 (on), 0 (off) and -1 (left out)."""
    good = run_sequence(spec.build(), seq)
    ious = iou(seq.gt[1:], np.nan_to_num(good.boxes[1:], nan=-1e6))
    gt_ok = np.all(np.isfinite(seq.gt[1:]), axis=1) & (seq.gt[1:, 2] > 0) & (seq.gt[1:, 3] > 0)
    label = np.full(ious.shape, -1, int)
    label[(ious >= ON_TARGET_IOU) & gt_ok] = 1
    label[(ious < OFF_TARGET_IOU) & gt_ok] = 0
    verif = good.verifications if good.verifications is not None else np.full(len(seq), np.nan)
    hidden_s, hidden_v = _occluded_signals(spec, seq, occlude_from)
    return {
        "score": np.concatenate([good.scores[1:], hidden_s]),
        "verification": np.concatenate([verif[1:], hidden_v]),
        "label": np.concatenate([label, np.zeros(hidden_s.size, int)]),
    }


def loss_signal_table(specs: list[TrackerSpec], sequences: list[Sequence], occlude_from: int = 10) -> dict:
    """ROC AUC of each signal (score, verification, combined) over the pooled frames of all sequences."""
    table = {}
    for spec in specs:
        parts = [signal_frames(spec, seq, occlude_from) for seq in sequences]
        score = np.concatenate([p["score"] for p in parts])
        verif = np.concatenate([p["verification"] for p in parts])
        label = np.concatenate([p["label"] for p in parts])
        on, off = label == 1, label == 0
        row = {"on_target_frames": int(on.sum()), "off_target_frames": int(off.sum())}
        for name, values in (("score", score), ("verification", verif),
                             ("combined", combined_signal(score, verif))):
            auc = roc_auc(values[on], values[off])
            row[f"roc_auc_{name}"] = None if not np.isfinite(auc) else round(auc, 4)
        table[spec.display] = row
    return table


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
    p.add_argument("--sgdvit-param", action="append", default=[], metavar="KEY=VALUE",
                   help="SGDViT tracking-step hyper-parameter, e.g. verify_high=-1 (gate off; repeatable)")
    p.add_argument("--sequence", action="append", default=[], help="only these sequences (repeatable)")
    p.add_argument("--roc", action="store_true",
                   help="instead: ROC AUC of score / verification / combined for on-target (IoU >= 0.5) vs "
                        "lost (IoU < 0.1, or target hidden) frames, pooled over the dataset")
    args = p.parse_args(argv)
    passive_omp_wait()
    specs = []
    for name in dict.fromkeys(args.tracker or ["sgdvit"]):
        kw: dict = {}
        if name == "sgdvit":
            kw = {"precision": args.precision, **parse_params(args.sgdvit_param)}
            if args.checkpoint:
                kw["checkpoint"] = str(args.checkpoint)
        elif name == "nano" and args.nano_model:
            kw = {"model_dir": str(args.nano_model)}
        specs.append(TrackerSpec(name, kw))
    try:
        sequences = load_dataset(args.dataset)
        if args.sequence:
            sequences = select_named(list(sequences), args.sequence, f"--sequence ({args.dataset})",
                                     error=DatasetError)
        if args.roc:
            roc = loss_signal_table(specs, list(sequences))
        else:
            table = {s.name: {seq.name: analyse(s, seq) for seq in sequences} for s in specs}
    except (DatasetError, TrackerError) as exc:
        print(f"lost_target: {exc}", file=sys.stderr)
        return 1
    if args.roc:
        if args.json:
            args.json.write_text(json.dumps(roc, indent=2) + "\n")
        print(f"{'tracker':<8} {'on':>6} {'off':>6} {'AUC score':>10} {'AUC verif':>10} {'AUC comb':>10}")
        for tname, r in roc.items():
            cells = [("-" if r[k] is None else f"{r[k]:.3f}") for k in
                     ("roc_auc_score", "roc_auc_verification", "roc_auc_combined")]
            print(f"{tname:<8} {r['on_target_frames']:>6} {r['off_target_frames']:>6} "
                  f"{cells[0]:>10} {cells[1]:>10} {cells[2]:>10}")
        return 0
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
