"""One-pass evaluation runner: run trackers over sequences (optionally in worker processes) and score them.

A tracker is described by a picklable `TrackerSpec` (name + make_tracker kwargs) so that each worker process
builds its own instance. Results are written in the pysot layout, one `x,y,w,h` line per frame.
"""

from __future__ import annotations

import logging
import math
import multiprocessing
import os
import time
from collections.abc import Callable
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np

from tracker.baselines import make_tracker
from tracker.eval.datasets import Sequence
from tracker.eval.metrics import AggregateScores, SequenceScores, aggregate, score_sequence
from tracker.types import Tracker, TrackerError

logger = logging.getLogger(__name__)


@dataclass(frozen=True)
class TrackerSpec:
    """How to build a tracker in any process: `make_tracker(name, **kwargs)`, reported under `label`."""

    name: str
    kwargs: dict = field(default_factory=dict)
    label: str = ""

    @property
    def display(self) -> str:
        return self.label or self.name

    def build(self) -> Tracker:
        return make_tracker(self.name, **dict(self.kwargs))


@dataclass
class SequenceRun:
    """One tracker on one sequence: the boxes (NaN rows = failed frames), scores and timing."""

    sequence: str
    boxes: np.ndarray  # (N, 4); row 0 is the init box
    scores: np.ndarray  # (N,); NaN on frame 0
    track_s: float  # total seconds in initialize + track calls (image decoding excluded)
    n_failed: int
    verifications: np.ndarray | None = None  # (N,) TrackResult.verification; NaN where the tracker has none

    @property
    def fps(self) -> float:
        return len(self.boxes) / self.track_s if self.track_s > 0 else math.nan


def run_sequence(tracker: Tracker, seq: Sequence, on_frame: Callable[[], None] | None = None) -> SequenceRun:
    """OPE: initialise on frame 0's GT box, then track every later frame once."""
    n = len(seq)
    boxes = np.full((n, 4), np.nan)
    scores = np.full(n, np.nan)
    verifications = np.full(n, np.nan)
    elapsed = 0.0
    n_failed = 0
    for i, path in enumerate(seq.frames):
        frame = cv2.imread(str(path), cv2.IMREAD_COLOR)
        if frame is None:
            raise TrackerError(f"cannot read image {path} (sequence {seq.name}, frame {i + 1})")
        t0 = time.perf_counter()
        try:
            if i == 0:
                tracker.initialize(frame, seq.init_box)
            else:
                result = tracker.track(frame)
        except TrackerError as exc:
            raise TrackerError(f"sequence {seq.name}, frame {i + 1} ({path.name}): {exc}") from exc
        elapsed += time.perf_counter() - t0
        if i == 0:
            boxes[0] = seq.gt[0]
        else:
            scores[i] = result.score
            verifications[i] = result.verification
            if result.ok and result.box is not None:
                boxes[i] = result.box.as_tuple()
            else:
                n_failed += 1
        if on_frame is not None:
            on_frame()
    return SequenceRun(seq.name, boxes, scores, elapsed, n_failed, verifications)


def write_boxes(path: Path, boxes: np.ndarray) -> None:
    """pysot result file: `x,y,w,h` per frame; failed frames are written as `nan,nan,nan,nan`."""
    path.parent.mkdir(parents=True, exist_ok=True)
    lines = [
        ",".join("nan" if not np.isfinite(v) else f"{v:.4f}".rstrip("0").rstrip(".") for v in row)
        for row in boxes
    ]
    path.write_text("\n".join(lines) + "\n")


def _worker_init(threads: int, needs_torch: bool) -> None:
    cv2.setNumThreads(threads)
    if needs_torch:  # importing torch costs seconds per worker; only the SGDViT tracker needs it
        import torch

        torch.set_num_threads(threads)


def _worker(spec: TrackerSpec, seq: Sequence) -> SequenceRun:
    return run_sequence(spec.build(), seq)


@dataclass
class TrackerReport:
    """Everything the toolkit knows about one tracker on one dataset."""

    label: str
    runs: dict[str, SequenceRun]
    scores: dict[str, SequenceScores]
    overall: AggregateScores
    by_attribute: dict[str, AggregateScores]

    @property
    def fps(self) -> float:
        total_s = sum(r.track_s for r in self.runs.values())
        frames = sum(len(r.boxes) for r in self.runs.values())
        return frames / total_s if total_s > 0 else math.nan


def score_runs(label: str, sequences: list[Sequence], runs: dict[str, SequenceRun]) -> TrackerReport:
    """Score every run against its GT and aggregate overall and per attribute."""
    scores = {s.name: score_sequence(s.gt, runs[s.name].boxes) for s in sequences}
    by_attr: dict[str, list[SequenceScores]] = {}
    for s in sequences:
        for a in s.attributes:
            by_attr.setdefault(a, []).append(scores[s.name])
    return TrackerReport(
        label=label,
        runs=runs,
        scores=scores,
        overall=aggregate(list(scores.values())),
        by_attribute={a: aggregate(v) for a, v in sorted(by_attr.items())},
    )


def evaluate(
    specs: list[TrackerSpec],
    sequences: list[Sequence],
    workers: int = 1,
    progress: bool = True,
) -> dict[str, TrackerReport]:
    """Run every tracker on every sequence (in `workers` processes when > 1) and score them."""
    if not sequences:
        raise ValueError("no sequences to evaluate")
    if workers < 1:
        raise ValueError(f"workers must be >= 1; got {workers}")
    labels = [s.display for s in specs]
    if len(set(labels)) != len(labels):
        raise ValueError(f"tracker labels must be unique; got {labels}")
    from tqdm import tqdm

    total_frames = sum(len(s) for s in sequences) * len(specs)
    runs: dict[str, dict[str, SequenceRun]] = {s.display: {} for s in specs}
    with tqdm(total=total_frames, unit="frame", desc="OPE", disable=not progress, dynamic_ncols=True) as bar:
        if workers == 1:
            for spec in specs:
                tracker = spec.build()
                for seq in sequences:
                    bar.set_postfix_str(f"{spec.display}/{seq.name}")
                    runs[spec.display][seq.name] = run_sequence(tracker, seq, on_frame=lambda: bar.update(1))
        else:
            threads = max(1, (os.cpu_count() or 1) // workers)
            # Build each tracker once in the parent first so that a bad option fails fast, not in N workers.
            for spec in specs:
                spec.build()
            # spawn, not fork: forking a process that holds OpenCV / OpenMP thread pools can deadlock the child.
            ctx = multiprocessing.get_context("spawn")
            with ProcessPoolExecutor(
                max_workers=workers,
                mp_context=ctx,
                initializer=_worker_init,
                initargs=(threads, any(s.name == "sgdvit" for s in specs)),
            ) as pool:
                futures = {
                    pool.submit(_worker, spec, seq): (spec.display, seq)
                    for spec in specs
                    for seq in sequences
                }
                for fut in as_completed(futures):
                    label, seq = futures[fut]
                    runs[label][seq.name] = fut.result()
                    bar.update(len(seq))
                    bar.set_postfix_str(f"{label}/{seq.name}")
    return {label: score_runs(label, sequences, runs[label]) for label in labels}


def _agg_dict(agg: AggregateScores) -> dict:
    return {
        "precision": round(agg.precision_20px, 6),
        "norm_precision": round(agg.norm_precision_020, 6),
        "success_auc": round(agg.success_auc, 6),
        "n_sequences": agg.n_sequences,
    }


def summary_dict(reports: dict[str, TrackerReport], dataset: str = "") -> dict:
    """The JSON summary: {"trackers": {NAME: {precision, norm_precision, success_auc, fps, sequences, ...}}}."""
    out: dict = {"dataset": dataset, "trackers": {}}
    for label, rep in reports.items():
        seqs = {}
        for name, sc in rep.scores.items():
            run = rep.runs[name]
            finite = run.scores[np.isfinite(run.scores)]
            seqs[name] = {
                "precision": round(sc.precision_20px, 6),
                "norm_precision": round(sc.norm_precision_020, 6),
                "success_auc": round(sc.success_auc, 6),
                "fps": round(run.fps, 3),
                "frames": len(run.boxes),
                "failed_frames": run.n_failed,
                "score_median": round(float(np.median(finite)), 6) if finite.size else None,
            }
        entry = _agg_dict(rep.overall)
        entry["fps"] = round(rep.fps, 3)
        entry["sequences"] = seqs
        entry["attributes"] = {a: _agg_dict(agg) for a, agg in rep.by_attribute.items()}
        out["trackers"][label] = entry
    return out
