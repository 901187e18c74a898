"""`followme demo [--out DIR] [--seconds S] [--mode orbit ...]`: the synthetic world, the simulated PX4, the
default SGDViT weights: take off, lock on to the known target, follow (or orbit) for about 60 simulated seconds,
land; prints the summary.
"""
from __future__ import annotations

import argparse
import json
import logging
import time
from pathlib import Path
from typing import TYPE_CHECKING, Any

from app import pipeline, preflight
from app.preflight import Exit, PreflightError, run_guarded, run_preflight
from app.progress import RunWatch
from app.recording import unused_out_dir
from app.run.fly import add_mode_arguments, load_station, mode_overrides
from app.run.simrun import run_world
from app.summary import print_summary
from tracker.baselines import make_tracker

if TYPE_CHECKING:
    from app.config import TrackerSection
    from app.pipeline import Tracker

log = logging.getLogger(__name__)


def default_out_dir(prefix: str) -> Path:
    return Path("runs") / f"{prefix}-{time.strftime('%Y%m%d-%H%M%S')}"


def demo_tracker(section: TrackerSection) -> tuple[Tracker, str, str]:
    """(tracker, name, why) for the demo. Only here, and only for the shipped SGDViT weights (no checkpoint
    configured), a tracker that does not load is replaced by a baseline - and the reason says so. A tracker the
    user chose (--tracker, --checkpoint, --nano-model) is used as chosen or fails the pre-flight."""
    try:
        tracker = preflight.build_checked_tracker(section)  # by the module: a test replaces it
    except PreflightError as exc:
        if section.name != "sgdvit" or section.checkpoint:
            raise
        log.error("%s", exc)
        folder = pipeline.nano_model_dir(section.nano_model_dir)
        if folder is not None:
            try:
                return make_tracker("nano", model_dir=folder), "nano", f"the shipped SGDViT weights do not load ({exc})"
            except Exception as nano_exc:  # noqa: BLE001 - reported in the reason, MIL needs no files
                log.error("NanoTrack does not load either: %s", nano_exc)
        return make_tracker("mil"), "mil", f"the shipped SGDViT weights do not load ({exc}) and no NanoTrack model"
    if section.name == "sgdvit":
        why = f"checkpoint {section.checkpoint}" if section.checkpoint else "the shipped default weights"
    elif section.name == "nano":
        why = f"NanoTrack model {getattr(tracker, 'model_dir', section.nano_model_dir)}"
    elif section.name == "oracle":
        why = "ground truth from the synthetic world (pipeline test, no network)"
    else:
        why = "the OpenCV MIL baseline"
    return tracker, section.name, why


def _no_operator(pipe: Any, _session: Any, _world: Any) -> None:
    """The demo has nobody to confirm a re-acquisition candidate: `confirm` logs one instead of waiting; and it says
    how it goes every few seconds (app/progress.py)."""
    pipe.reacquire.operator_attached = False
    RunWatch(pipe, "demo").start()


def main(argv: list[str]) -> int:
    parser = argparse.ArgumentParser(prog="followme demo", description=__doc__)
    parser.add_argument("--out", help="output folder (default runs/demo-TIME)")
    parser.add_argument("--seconds", type=float, default=None, help="simulated seconds of following (default 60)")
    parser.add_argument("--config", default="demo", help="station file (default demo: ./config/ first)")
    parser.add_argument("--tracker", choices=["sgdvit", "nano", "mil", "oracle"], help="override the tracker")
    parser.add_argument("--checkpoint", help="SGDViT weights (default: the shipped ones)")
    parser.add_argument("--nano-model", help="NanoTrack model folder for --tracker nano (default: the station's "
                                             "tracker.nano_model_dir, else $FOLLOWME_NANO_MODEL)")
    parser.add_argument("--precision", choices=["bf16", "fp32"])
    parser.add_argument("--speedup", type=float, help="fixed sim speed-up instead of calibrating")
    parser.add_argument("--autopilot", choices=["px4", "ardupilot"], help="simulated autopilot personality")
    parser.add_argument("--json", action="store_true", help="print summary.json instead of the table")
    parser.add_argument("--target-speed-m-s", type=float, help="the world's target speed (0: a still target; "
                                                               "overrides world.target_speed_m_s)")
    parser.add_argument("--gimbal", action="store_true",
                        help="the simulated vehicle carries a gimbal and the station uses it (gimbal.enabled on; "
                             "either backend drives it)")
    add_mode_arguments(parser)
    args = parser.parse_args(argv)
    out_holder: list[Path] = []

    def body() -> int:
        overrides: dict[str, Any] = mode_overrides(args)
        if args.tracker:
            overrides.setdefault("tracker", {})["name"] = args.tracker
        if args.checkpoint:
            overrides.setdefault("tracker", {})["checkpoint"] = args.checkpoint
        if args.nano_model:
            overrides.setdefault("tracker", {})["nano_model_dir"] = args.nano_model
        if args.precision:
            overrides.setdefault("tracker", {})["precision"] = args.precision
        if args.target_speed_m_s is not None:
            overrides.setdefault("world", {})["target_speed_m_s"] = args.target_speed_m_s
        if args.autopilot:
            overrides.setdefault("link", {}).update(
                {"autopilot": args.autopilot, "backend": "mavsdk" if args.autopilot == "px4" else "pymavlink"})
        if args.gimbal:
            overrides.setdefault("gimbal", {})["enabled"] = "on"
            overrides.setdefault("sim", {})["gimbal"] = True
        config, path = load_station("demo", args.config, overrides)
        if config.world is None:
            raise PreflightError(Exit.CONFIG, f"{path}: the demo needs a world: section")
        run_preflight(config, allow_sim=True)
        tracker, tracker_name, why = demo_tracker(config.tracker)
        print(f"followme demo: tracker {tracker_name}: {why}", flush=True)
        seconds = args.seconds if args.seconds is not None else (config.mission.duration_s or 60.0)
        out = unused_out_dir("demo", Path(args.out) if args.out else default_out_dir("demo"))
        out_holder.append(out)

        started = time.monotonic()
        summary = run_world(config, out, tracker, seconds=seconds, speedup=args.speedup, on_pipeline=_no_operator)
        summary["tracker"] = tracker_name
        summary["tracker_why"] = why
        summary["demo_wall_s"] = time.monotonic() - started
        (out / "summary.json").write_text(json.dumps(summary, indent=2, default=str), encoding="utf-8")
        if args.json:
            print(json.dumps(summary, indent=2, default=str))
        else:
            print_summary(summary, out)
            print(f"  {'command wall time (s)':<26} {summary['demo_wall_s']:.1f} (the run wall time plus the "
                  "speed calibration, the autopilot's boot and the landing)")
        return int(Exit.OK)

    return run_guarded("demo", body, lambda: out_holder[0] if out_holder else None)
