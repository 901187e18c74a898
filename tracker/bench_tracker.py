"""`followme bench tracker`: median time of the whole `track()` step per frame, for every tracker on the same frames.

SGDViT in fp32 and bf16 (crop + network + post-processing), NanoTrack and MIL, on a folder of OTB-style sequences.
"""

from __future__ import annotations

import argparse
import json
import logging
import os
import platform
import sys
import time
from pathlib import Path

import cv2
import numpy as np

from tracker.baselines import make_tracker
from tracker.eval.datasets import DatasetError, load_dataset
from tracker.inference import DEFAULT_WEIGHTS, SGDViTTracker
from tracker.model import build_sgdvit
from tracker.omp import configure_omp_wait_policy
from tracker.types import Tracker, TrackerError

logger = logging.getLogger(__name__)


def _default_dataset() -> Path | None:
    shared = os.environ.get("FOLLOWME_SHARED_DIR")
    cands = [Path(shared) / "data" / "sequences"] if shared else []
    cands.append(Path(__file__).resolve().parents[2] / "shared" / "data" / "sequences")
    return next((c for c in cands if c.is_dir()), None)


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="followme bench tracker", description=__doc__.splitlines()[0])
    p.add_argument("--dataset", type=Path, help="folder of tracking sequences (each img/ + groundtruth_rect.txt, "
                                                "e.g. UAV123); default: $FOLLOWME_SHARED_DIR/data/sequences, or "
                                                "../shared/data/sequences beside a development checkout")
    p.add_argument("--frames", type=int, default=60, help="frames tracked per sequence (default 60)")
    p.add_argument("--warmup", type=int, default=3, help="untimed frames per sequence first (default 3)")
    p.add_argument("--checkpoint", type=Path, help="SGDViT weights (default weights; random init if absent)")
    p.add_argument("--nano-model", type=Path, help="NanoTrack ONNX folder (default $FOLLOWME_NANO_MODEL, else the "
                                                   "shipped NanoTrack v2)")
    p.add_argument(
        "--tracker",
        action="append",
        choices=("sgdvit-fp32", "sgdvit-bf16", "nano", "mil"),
        help="subset to run (repeatable; default all)",
    )
    p.add_argument("--threads", type=int, help="torch / OpenCV threads (default: library default)")
    p.add_argument("--json", nargs="?", const="-", help="write JSON (to FILE, or stdout with no FILE)")
    return p


def _sgdvit(precision: str, checkpoint: Path | None) -> tuple[Tracker, str]:
    if checkpoint is None and not DEFAULT_WEIGHTS.is_file():
        logger.warning(
            "no SGDViT weights at %s: timing a randomly initialised reference model", DEFAULT_WEIGHTS
        )
        return SGDViTTracker(model=build_sgdvit("reference"), precision=precision), "random-init (speed only)"
    tracker = SGDViTTracker(checkpoint=checkpoint, precision=precision)
    return tracker, str(checkpoint or DEFAULT_WEIGHTS)


def _time_tracker(tracker: Tracker, sequences: list, frames: int, warmup: int) -> list[float]:
    times_ms: list[float] = []
    for seq in sequences:
        paths = seq.frames[: frames + warmup + 1]
        for i, path in enumerate(paths):
            frame = cv2.imread(str(path), cv2.IMREAD_COLOR)
            if frame is None:
                raise TrackerError(f"cannot read image {path}")
            if i == 0:
                tracker.initialize(frame, seq.init_box)
                continue
            t0 = time.perf_counter()
            tracker.track(frame)
            dt = (time.perf_counter() - t0) * 1000.0
            if i > warmup:
                times_ms.append(dt)
    return times_ms


def _cpu_name() -> str:
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine()


def passive_omp_wait() -> str:
    """The OpenMP wait policy for this process (see tracker.omp): sleeping waiters only on a busy machine."""
    return configure_omp_wait_policy()


def main(argv: list[str]) -> int:
    args = build_parser().parse_args(argv)
    omp_wait = passive_omp_wait()
    dataset = args.dataset or _default_dataset()
    if dataset is None:
        print(
            "followme bench tracker: it times real footage: pass --dataset DIR, a folder of sequences (img/ + "
            "groundtruth_rect.txt each); none found at $FOLLOWME_SHARED_DIR or ../shared/data/sequences",
            file=sys.stderr,
        )
        return 2
    if args.frames < 1 or args.warmup < 0:
        print("followme bench tracker: --frames must be >= 1 and --warmup >= 0", file=sys.stderr)
        return 2
    if args.threads:
        cv2.setNumThreads(args.threads)
        import torch

        torch.set_num_threads(args.threads)
    try:
        sequences = load_dataset(dataset)
    except DatasetError as exc:
        print(f"followme bench tracker: {exc}", file=sys.stderr)
        return 1
    wanted = args.tracker or ["sgdvit-fp32", "sgdvit-bf16", "nano", "mil"]
    rows: dict[str, dict] = {}
    for name in dict.fromkeys(wanted):
        try:
            if name.startswith("sgdvit"):
                tracker, weights = _sgdvit(name.split("-")[1], args.checkpoint)
                note = f"weights: {weights}; precision used: {tracker.precision}"  # type: ignore[attr-defined]
            else:
                kwargs = {"model_dir": str(args.nano_model)} if name == "nano" and args.nano_model else {}
                tracker, note = make_tracker(name, **kwargs), ""
        except TrackerError as exc:
            logger.warning("skipping %s: %s", name, exc)
            rows[name] = {"skipped": str(exc)}
            continue
        logger.info("timing %s on %d sequences x %d frames", name, len(sequences), args.frames)
        times = np.array(_time_tracker(tracker, sequences, args.frames, args.warmup))
        med = float(np.median(times))
        rows[name] = {
            "median_ms": round(med, 3),
            "p90_ms": round(float(np.percentile(times, 90)), 3),
            "fps_at_median": round(1000.0 / med, 2),
            "frames": int(times.size),
            "note": note,
        }
    import torch

    result = {
        "dataset": str(dataset),
        "sequences": [s.name for s in sequences],
        "frames_per_sequence": args.frames,
        "machine": {
            "cpu": _cpu_name(),
            "cores": os.cpu_count(),
            "torch_threads": torch.get_num_threads(),
            "omp_wait_policy": omp_wait,
            "load_avg_1min": round(os.getloadavg()[0], 2) if hasattr(os, "getloadavg") else None,
        },
        "trackers": rows,
    }
    if args.json:
        text = json.dumps(result, indent=2)
        if args.json == "-":
            print(text)
            return 0
        Path(args.json).write_text(text + "\n")
    print(f"{'tracker':<12} {'median ms':>10} {'p90 ms':>8} {'fps':>8}  note")
    for name, r in rows.items():
        if "skipped" in r:
            print(f"{name:<12} {'-':>10} {'-':>8} {'-':>8}  skipped: {r['skipped']}")
        else:
            print(
                f"{name:<12} {r['median_ms']:>10.1f} {r['p90_ms']:>8.1f} {r['fps_at_median']:>8.1f}  {r['note']}"
            )
    print(f"(load average {result['machine']['load_avg_1min']} on {os.cpu_count()} cores while measuring)")
    return 0
