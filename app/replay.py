"""`followme replay VIDEO_OR_FOLDER --box X,Y,W,H [--out DIR]`: recorded footage through the whole pipeline
against the simulated autopilot (open loop: the commands fly the simulated vehicle but do not move the camera).
"""
from __future__ import annotations

import argparse
import logging
import sys
import time
from pathlib import Path
from typing import Any

from app.config import StationConfig, StationConfigError, config_dir, load, station_path

log = logging.getLogger(__name__)


def run_replay(config: StationConfig, out_dir: Path, tracker: Any, *, speedup: float | None = None,
               on_session: Any = None) -> dict:
    """Replay config.source through the pipeline against the simulated autopilot; returns the summary."""
    from app.ingest import VideoSource
    from app.pipeline import Pipeline
    from app.simrun import sim_session, takeoff_fn

    if speedup is None:
        speedup = 1.0 if config.sim is None or config.sim.speedup == "auto" else float(config.sim.speedup)
    with sim_session(config, speedup) as session:
        if on_session is not None:
            on_session(session)
        extras = {"tracker": getattr(tracker, "name", type(tracker).__name__), "source": config.source.uri}
        pipe = Pipeline(config, link=session.link, source=None, tracker=tracker, out_dir=out_dir,  # type: ignore[arg-type]
                        time_scale=speedup, extra_summary=lambda: extras)
        src = config.source
        pipe.source = VideoSource(src.uri, pace=src.pace, fps=src.fps, loop=False, stall_report_s=src.stall_report_s,
                                  clock=pipe.clock)
        takeoff = takeoff_fn(session, config.mission.takeoff_alt_m) if config.mission.takeoff else None
        summary = pipe.run(takeoff=takeoff, end_action=config.mission.end_action)
        summary["frames_in_source"] = pipe.source.stats().get("frames_read")
        summary["sim_setpoints"] = len(session.sim.setpoints)
        pipe.write_summary()
        return summary


def main(argv: list[str]) -> int:
    from app.demo import default_out_dir, make_tracker_or_fallback, print_summary

    parser = argparse.ArgumentParser(prog="followme replay", description=__doc__)
    parser.add_argument("source", help="video file (mp4, avi, ...) or a folder of images")
    parser.add_argument("--box", required=True, help="target box on the first frame: X,Y,W,H pixels or X,Y,W,Hn")
    parser.add_argument("--at", type=float, default=0.0, help="apply the box at this stream time (s)")
    parser.add_argument("--out", help="output folder (default runs/replay-TIME)")
    parser.add_argument("--config", default=str(config_dir() / "replay.yaml"), help="station file (default replay)")
    parser.add_argument("--tracker", choices=["sgdvit", "nano", "mil"], help="override the tracker")
    parser.add_argument("--checkpoint", help="SGDViT weights")
    parser.add_argument("--fps", type=float, help="frame rate of an image folder")
    parser.add_argument("--realtime", action="store_true", help="play at the video's frame rate (drop frames)")
    parser.add_argument("--no-auto-follow", action="store_true", help="lock on but do not command")
    parser.add_argument("--speedup", type=float, help="simulated autopilot speed-up")
    args = parser.parse_args(argv)
    overrides: dict[str, Any] = {
        "source": {"uri": args.source, "pace": "realtime" if args.realtime else "asap"},
        "target": {"box": args.box, "at_time_s": args.at, "auto_follow": not args.no_auto_follow},
    }
    if args.fps:
        overrides["source"]["fps"] = args.fps
    if args.tracker:
        overrides["tracker"] = {"name": args.tracker}
    if args.checkpoint:
        overrides.setdefault("tracker", {})["checkpoint"] = args.checkpoint
    try:
        config = load(station_path(args.config), overrides)
    except StationConfigError as exc:
        print(f"followme replay: invalid configuration, nothing started:\n{exc}", file=sys.stderr)
        return 2
    if not Path(args.source).exists():
        print(f"followme replay: no such video or folder: {args.source}", file=sys.stderr)
        return 2
    out = Path(args.out) if args.out else default_out_dir("replay")
    tracker, name = make_tracker_or_fallback(config.tracker)
    started = time.monotonic()
    try:
        summary = run_replay(config, out, tracker, speedup=args.speedup)
    except Exception as exc:
        log.exception("replay failed")
        print(f"followme replay: failed: {type(exc).__name__}: {exc}", file=sys.stderr)
        return 1
    print_summary(summary, out)
    print(f"  {'tracker':<26} {name}")
    print(f"  {'wall time (s)':<26} {time.monotonic() - started:.1f}")
    return 0
