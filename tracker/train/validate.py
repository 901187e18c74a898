"""Periodic validation during training: OPE success AUC on a sequence folder and on seeded synthetic clips.

Runs a copy of the model through `tracker.inference.SGDViTTracker`, so the training weights are untouched.
"""
from __future__ import annotations

import copy
import logging
import time
from functools import lru_cache
from pathlib import Path

import cv2
import numpy as np
import torch

from tracker.eval.datasets import load_dataset, select_named
from tracker.eval.metrics import score_sequence
from tracker.inference import SGDViTTracker
from tracker.synthetic import synthetic_sequence
from tracker.types import TrackerError

log = logging.getLogger(__name__)

SYNTHETIC_VAL_SEED0 = 900_000  # validation clips use seeds far from anything the pair generator draws


def track_frames(tracker, frames, init_box) -> np.ndarray:
    """OPE over in-memory (or lazily read) frames: init on frame 0, track the rest; NaN rows for failures."""
    boxes = np.full((len(frames), 4), np.nan)
    for i, frame in enumerate(frames):
        if isinstance(frame, (str, Path)):
            frame = cv2.imread(str(frame), cv2.IMREAD_COLOR)
            if frame is None:
                raise TrackerError(f"cannot read validation frame {frames[i]}")
        if i == 0:
            tracker.initialize(frame, tuple(float(v) for v in init_box))
            boxes[0] = init_box
            continue
        res = tracker.track(frame)
        if res.ok and res.box is not None:
            boxes[i] = res.box.as_tuple()
    return boxes


@lru_cache(maxsize=4)
def _synthetic_set(n: int, n_frames: int) -> tuple:
    return tuple(synthetic_sequence(SYNTHETIC_VAL_SEED0 + k, n_frames) for k in range(n))


def success_auc(gt: np.ndarray, pred: np.ndarray) -> float:
    return score_sequence(gt, pred).success_auc


def validate(model: torch.nn.Module, vcfg) -> dict[str, float]:
    """{val_<seq>: AUC, val_real, val_synthetic, val_score}; val_score is the mean of the available groups."""
    t0 = time.perf_counter()
    net = copy.deepcopy(model).cpu().float().eval()
    out: dict[str, float] = {}
    groups = []
    if vcfg.sequences:
        aucs = []
        sequences = list(load_dataset(vcfg.sequences))
        if vcfg.include:
            sequences = select_named(sequences, vcfg.include, f"validation.include ({vcfg.sequences})")
        for seq in sequences:
            n = len(seq) if not vcfg.max_frames else min(len(seq), vcfg.max_frames)
            trk = SGDViTTracker(model=net, precision=vcfg.precision, **vcfg.postprocess)
            pred = track_frames(trk, list(seq.frames[:n]), seq.gt[0])
            auc = success_auc(seq.gt[:n], pred)
            out[f"val_{seq.name}"] = auc
            aucs.append(auc)
        if aucs:
            out["val_real"] = float(np.mean(aucs))
            groups.append(out["val_real"])
    if vcfg.synthetic_sequences:
        aucs = []
        for frames, gt in _synthetic_set(vcfg.synthetic_sequences, vcfg.synthetic_frames):
            trk = SGDViTTracker(model=net, precision=vcfg.precision, **vcfg.postprocess)
            aucs.append(success_auc(gt, track_frames(trk, frames, gt[0])))
        out["val_synthetic"] = float(np.mean(aucs))
        groups.append(out["val_synthetic"])
    if groups:
        out["val_score"] = float(np.mean(groups))
    out["val_seconds"] = time.perf_counter() - t0
    log.info("validation: %s", ", ".join(f"{k}={v:.3f}" for k, v in out.items()))
    return out
