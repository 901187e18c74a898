"""`followme replay VIDEO_OR_FOLDER --box X,Y,W,H [--out DIR]`: recorded footage through the whole pipeline
against the simulated autopilot (open loop: the commands fly the simulated vehicle but do not move the camera).
"""
from __future__ import annotations

import argparse
import logging
import sys
import time
from pathlib import Path
from typing import TYPE_CHECKING, Any

from app.config import StationConfig
from app.ingest import VideoSource, classify, read_groundtruth, resolve_sequence
from app.pipeline import Pipeline
from app.preflight import Exit, PreflightError, build_checked_tracker, run_guarded, run_preflight
from app.progress import RunWatch
from app.recording import unused_out_dir
from app.run.demo import default_out_dir
from app.run.fly import cli_box, load_station
from app.run.simrun import sim_session, takeoff_fn
from app.summary import print_summary

if TYPE_CHECKING:
    from app.pipeline import Tracker

log = logging.getLogger(__name__)


def run_replay(config: StationConfig, out_dir: Path, tracker: Tracker, *, speedup: float | None = None,
               on_session: Any = None, truth_boxes: list | None = None, on_pipeline: Any = None) -> dict:
    """Replay config.source through the pipeline against the simulated autopilot; returns the summary.
    `truth_boxes`: the sequence's ground truth per frame (recorded beside the tracker's box, scored);
    `on_pipeline(pipe)`: called once the pipeline and its source exist, before it runs."""
    if speedup is None:
        speedup = 1.0 if config.sim is None or config.sim.speedup == "auto" else float(config.sim.speedup)
    with sim_session(config, speedup) as session:
        if on_session is not None:
            on_session(session)
        extras = {"tracker": getattr(tracker, "name", type(tracker).__name__), "source": config.source.uri}
        pipe = Pipeline(config, link=session.link, source=None, tracker=tracker, out_dir=out_dir,
                        time_scale=speedup, extra_summary=lambda: extras)
        src = config.source
        pipe.source = VideoSource(src.uri, pace=src.pace, fps=src.fps, loop=False, stall_report_s=src.stall_report_s,
                                  clock=pipe.clock, truth_boxes=truth_boxes)
        if on_pipeline is not None:
            on_pipeline(pipe)
        takeoff = takeoff_fn(session, config.mission.takeoff_alt_m) if config.mission.takeoff else None
        summary = pipe.run(takeoff=takeoff, end_action=config.mission.end_action)
        summary["frames_in_source"] = pipe.source.stats().get("frames_read")
        summary["sim_setpoints"] = len(session.sim.setpoints)
        summary["open_loop"] = True  # centring and range are the recorded camera's, not the follow's
        pipe.write_summary()
        return summary


def main(argv: list[str]) -> int:
    parser = argparse.ArgumentParser(prog="followme replay", description=__doc__)
    parser.add_argument("source", help="video file (mp4, avi, ...), a folder of images, or a sequence folder "
                                       "(img/ + groundtruth_rect.txt)")
    parser.add_argument("--box", help="target box on the first frame: X,Y,W,H pixels or X,Y,W,Hn (default for a "
                                      "sequence folder: its first ground-truth box)")
    parser.add_argument("--at", type=float, default=0.0, help="apply the box at this stream time (s)")
    parser.add_argument("--out", help="output folder (default runs/replay-TIME)")
    parser.add_argument("--config", default="replay", help="station file (default replay: ./config/ first)")
    parser.add_argument("--tracker", choices=["sgdvit", "nano", "mil"], help="override the tracker")
    parser.add_argument("--checkpoint", help="SGDViT weights")
    parser.add_argument("--nano-model", help="NanoTrack model folder (tracker nano)")
    parser.add_argument("--fps", type=float, help="frame rate of an image folder")
    parser.add_argument("--realtime", action="store_true", help="play at the video's frame rate (drop frames)")
    parser.add_argument("--no-auto-follow", action="store_true", help="lock on but do not command")
    parser.add_argument("--speedup", type=float, help="simulated autopilot speed-up")
    args = parser.parse_args(argv)
    out_holder: list[Path] = []

    def body() -> int:
        uri = args.source
        box = cli_box("replay", args.box)
        box_origin = "--box"
        truth = None
        if not Path(uri).exists():
            raise PreflightError(Exit.SOURCE, f"video source {uri!r}: no such video or folder")
        if classify(uri) == "folder":
            folder, gt_path = resolve_sequence(uri)
            uri = str(folder)
            if gt_path is not None:
                truth = read_groundtruth(gt_path)
                print(f"followme replay: sequence: images {folder}, ground truth {gt_path}", file=sys.stderr)
                if box is None and truth and truth[0] is not None:
                    box = ",".join(f"{v:g}" for v in truth[0])
                    box_origin = f"the first ground-truth box of {gt_path}"
        if box is None:
            raise PreflightError(Exit.CONFIG, "--box is required (no ground truth beside the source); allowed: "
                                              "X,Y,W,H pixels or X,Y,W,Hn normalized")
        overrides: dict[str, Any] = {
            "source": {"uri": uri, "pace": "realtime" if args.realtime else "asap"},
            "target": {"box": box, "at_time_s": args.at, "auto_follow": not args.no_auto_follow},
        }
        if args.fps:
            overrides["source"]["fps"] = args.fps
        if args.tracker:
            overrides["tracker"] = {"name": args.tracker}
        if args.checkpoint:
            overrides.setdefault("tracker", {})["checkpoint"] = args.checkpoint
        if args.nano_model:
            overrides.setdefault("tracker", {})["nano_model_dir"] = args.nano_model
        config, _ = load_station("replay", args.config, overrides)
        run_preflight(config, allow_sim=True, box_origin=box_origin)
        tracker = build_checked_tracker(config.tracker)
        out = unused_out_dir("replay", Path(args.out) if args.out else default_out_dir("replay"))
        out_holder.append(out)
        started = time.monotonic()

        summary = run_replay(config, out, tracker, speedup=args.speedup, truth_boxes=truth,
                             on_pipeline=lambda pipe: RunWatch(pipe, "replay").start())
        summary["tracker"] = config.tracker.name
        print_summary(summary, out)
        print(f"  {'command wall time (s)':<26} {time.monotonic() - started:.1f} (the run wall time plus the "
              "autopilot's boot)")
        return int(Exit.OK)

    return run_guarded("replay", body, lambda: out_holder[0] if out_holder else None)
