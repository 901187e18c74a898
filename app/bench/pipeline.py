"""`followme bench pipeline [--json]`: end-to-end latency from frame capture to setpoint sent (median, p95),
frames dropped and backlog at 30 fps live input, and replay throughput (as fast as possible), with SGDViT bf16
against the simulated PX4.

Input: a seeded synthetic clip (tracker.synthetic.synthetic_sequence) written as JPEGs, so the bench runs on a
fresh install; `--video PATH --box X,Y,W,H` uses your own footage.
"""
from __future__ import annotations

import argparse
import json
import logging
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from app.bench.world import merge_overrides, print_world_bench, run_world_bench
from app.config import TrackerSection, config_dir, load
from app.ingest import VideoSource
from app.pipeline import Pipeline, build_tracker
from app.recording import read_log
from app.run.simrun import sim_session, takeoff_fn
from tracker.synthetic import synthetic_sequence
from tracker.types import TrackerError

log = logging.getLogger(__name__)


def _tracker(name: str, precision: str, checkpoint: str | None) -> tuple[Any, str]:
    if name != "sgdvit":
        return build_tracker(TrackerSection(name=name)), name
    from tracker.inference import SGDViTTracker  # torch (~1.5 s): `bench pipeline --help` answers without it
    from tracker.model import build_sgdvit  # the same

    try:
        return SGDViTTracker(checkpoint=checkpoint, precision=precision), f"sgdvit {precision}"
    except TrackerError as exc:
        # latency does not depend on the weights: the same network, randomly initialised
        log.warning("%s; timing the untrained reference network instead", exc)
        return SGDViTTracker(model=build_sgdvit("reference"), precision=precision), \
            f"sgdvit {precision} (untrained weights: default weights missing)"


def _write_clip(folder: Path, frames: int, fps: float) -> str:
    images, gt = synthetic_sequence(seed=3, n_frames=frames, width_px=640, height_px=360, fps=fps)
    folder.mkdir(parents=True, exist_ok=True)
    for i, img in enumerate(images):
        cv2.imwrite(str(folder / f"{i:05d}.jpg"), img, [cv2.IMWRITE_JPEG_QUALITY, 92])
    x, y, w, h = (float(v) for v in gt[0])
    return f"{x:.1f},{y:.1f},{w:.1f},{h:.1f}"


def _thirds(values: list[float]) -> tuple[float | None, float | None]:
    if len(values) < 9:
        return None, None
    n = len(values) // 3
    return float(np.median(values[:n])), float(np.median(values[-n:]))


def run_bench(seconds: float, tracker_name: str, precision: str, checkpoint: str | None,
              video: str | None, box: str | None, out_root: Path, record: bool = False,
              max_frame_age_ms: float | None = None) -> dict:
    fps = 30.0
    with tempfile.TemporaryDirectory(prefix="followme-bench-") as tmp:
        if video is None:
            video = str(Path(tmp) / "clip")
            box = _write_clip(Path(video), int(seconds * fps), fps)
        assert box is not None
        results: dict[str, Any] = {"input_fps": fps, "source": video, "recording_video": record}
        base = load(config_dir() / "replay.yaml", {
            "source": {"uri": video, "fps": fps},
            "target": {"box": box, "auto_follow": True},
            "recording": {"video": False, "plots": False, "annotate_every_frame": False},
            "sim": {"speedup": 1.0, "boot_delay_s": 0.2, "ekf_gps_delay_s": 0.5},
            "control": {"follow": {"latency_compensation": False}},
        })
        tracker, label = _tracker(tracker_name, precision, checkpoint)
        results["tracker"] = label
        results["max_frame_age_ms"] = (max_frame_age_ms if max_frame_age_ms is not None
                                       else base.source.max_frame_age_ms)
        with sim_session(base, 1.0) as session:
            takeoff_fn(session, base.mission.takeoff_alt_m)()
            for mode, pace, schedule in (("live", "realtime", "fixed_rate"), ("replay", "asap", "per_frame")):
                source: dict[str, Any] = {"uri": video, "fps": fps, "pace": pace}
                if max_frame_age_ms is not None:
                    source["max_frame_age_ms"] = max_frame_age_ms
                config = load(config_dir() / "replay.yaml", {
                    "source": source,
                    "target": {"box": box, "auto_follow": True},
                    "recording": {"video": record, "plots": False, "annotate_every_frame": False},
                    "control": {"schedule": schedule, "follow": {"latency_compensation": False}},
                    "mission": {"takeoff": False, "end_action": "hold"},
                })
                out = out_root / mode
                pipe = Pipeline(config, link=session.link, source=None, tracker=tracker, out_dir=out)  # type: ignore[arg-type]
                pipe.source = VideoSource(video, pace=pace, fps=fps, clock=pipe.clock)
                started = time.monotonic()
                summary = pipe.run(end_action="hold")
                wall = time.monotonic() - started
                frames = [r for r in read_log(out / "log.jsonl") if r.get("type") == "frame"]
                frames.sort(key=lambda r: r["t_s"])
                lat = [r["latency_ms"] for r in frames if r.get("latency_ms") is not None]
                track = [r["track_ms"] for r in frames if r.get("track_ms") is not None]
                first, last = _thirds(lat)
                ingest = pipe.source.stats()
                results[mode] = {
                    "frames_in": ingest["frames_read"],
                    "frames_processed": len(frames),
                    "frames_dropped": ingest["frames_dropped"],
                    "frames_skipped_stale": pipe.frames_skipped_stale,
                    "latency_ms_median": summary.get("latency_ms_median"),
                    "latency_ms_p95": summary.get("latency_ms_p95"),
                    "latency_ms_median_first_third": first,
                    "latency_ms_median_last_third": last,
                    "tracker_ms_median": float(np.median(track)) if track else None,
                    "setpoint_hz": summary.get("setpoint_hz"),
                    "throughput_fps": len(frames) / wall if wall > 0 else None,
                    "wall_s": wall,
                }
                time.sleep(0.5)
        live = results["live"]
        growing = (live["latency_ms_median_first_third"] is not None
                   and live["latency_ms_median_last_third"] > 2.0 * live["latency_ms_median_first_third"] + 20.0)
        results["backlog_growing"] = bool(growing)
        results["target_latency_ms_median"] = 60.0
        results["meets_target"] = bool(live["latency_ms_median"] is not None and live["latency_ms_median"] <= 60.0
                                       and not growing)
        return results


def main(argv: list[str]) -> int:
    parser = argparse.ArgumentParser(prog="followme bench pipeline", description=__doc__)
    parser.add_argument("--seconds", type=float, default=10.0, help="length of the 30 fps input clip")
    parser.add_argument("--tracker", default="sgdvit", choices=["sgdvit", "nano", "mil"])
    parser.add_argument("--precision", default="bf16", choices=["bf16", "fp32"])
    parser.add_argument("--checkpoint", help="SGDViT weights (default: the shipped ones)")
    parser.add_argument("--video", help="your own clip (needs --box)")
    parser.add_argument("--box", help="target box on the first frame of --video")
    parser.add_argument("--out", default=None, help="where to keep the runs' logs (default: a temp folder)")
    parser.add_argument("--record", action="store_true",
                        help="also write the annotated video, as demo and fly do (default: log only)")
    parser.add_argument("--max-frame-age-ms", type=float, default=None,
                        help="source.max_frame_age_ms for the live run (default: the config's; 0 = off)")
    parser.add_argument("--world", action="store_true",
                        help="instead: the demo's closed loop at 1x, world rendered on a thread and in its own process "
                             "(app/bench/world.py)")
    parser.add_argument("--threads", type=int, default=None, help="torch threads (default: torch's own choice)")
    parser.add_argument("--override", help='--world: station overrides as JSON, e.g. \'{"link": {"setpoint_rate_hz": 30}}\'')
    parser.add_argument("--json", action="store_true")
    args = parser.parse_args(argv)
    if args.threads is not None:
        import torch

        torch.set_num_threads(max(1, args.threads))
    if args.world:
        return _world_main(args)
    if args.video and not args.box:
        print("followme bench pipeline: --video needs --box", file=sys.stderr)
        return 2
    with tempfile.TemporaryDirectory(prefix="followme-bench-out-") as tmp:
        out_root = Path(args.out) if args.out else Path(tmp)
        res = run_bench(args.seconds, args.tracker, args.precision, args.checkpoint, args.video, args.box, out_root,
                        record=args.record, max_frame_age_ms=args.max_frame_age_ms)
    if args.json:
        print(json.dumps(res, indent=2))
        return 0
    print(f"pipeline bench: {res['tracker']}, {res['input_fps']:.0f} fps input"
          f"{', annotated video recorded' if res['recording_video'] else ''}, "
          f"max frame age {res['max_frame_age_ms']:g} ms")
    for mode in ("live", "replay"):
        r = res[mode]
        print(f"  {mode:<7} frames {r['frames_processed']}/{r['frames_in']}  dropped {r['frames_dropped']}+{r['frames_skipped_stale']} stale  "
              f"latency median {r['latency_ms_median'] or float('nan'):.1f} ms  p95 {r['latency_ms_p95'] or float('nan'):.1f} ms  "
              f"track {r['tracker_ms_median'] or float('nan'):.1f} ms  throughput {r['throughput_fps']:.1f} fps")
    print(f"  backlog growing: {res['backlog_growing']}; target median <= 60 ms met: {res['meets_target']}")
    return 0


def _world_main(args: argparse.Namespace) -> int:
    tracker: dict[str, Any] = {"name": args.tracker, "precision": args.precision}
    if args.checkpoint:
        tracker["checkpoint"] = args.checkpoint
    overrides = merge_overrides({"tracker": tracker, "recording": {"video": bool(args.record), "plots": False}},
                                args.override)
    with tempfile.TemporaryDirectory(prefix="followme-bench-world-") as tmp:
        res = run_world_bench(args.seconds, overrides, Path(args.out) if args.out else Path(tmp))
    if args.json:
        print(json.dumps(res, indent=2, default=str))
    else:
        print_world_bench(res)
    return 0
