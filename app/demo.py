"""`followme demo [--out DIR] [--seconds S]`: the synthetic world, the simulated PX4, the default SGDViT weights:
take off, lock on to the known target, follow for about 60 simulated seconds, land; prints the summary.
"""
from __future__ import annotations

import argparse
import json
import logging
import sys
import time
from pathlib import Path
from typing import Any

from app.config import StationConfigError, config_dir, load, station_path

log = logging.getLogger(__name__)

SUMMARY_KEYS = ("frames", "success_auc", "center_within_15pct_frac", "range_err_frac", "setpoint_hz",
                "latency_ms_median")


def default_out_dir(prefix: str) -> Path:
    return Path("runs") / f"{prefix}-{time.strftime('%Y%m%d-%H%M%S')}"


def make_tracker_or_fallback(section: Any) -> tuple[Any, str]:
    """The configured tracker; for SGDViT without weights, say so clearly and fall back to the Nano baseline."""
    from app.pipeline import build_tracker
    from tracker.types import TrackerError

    try:
        return build_tracker(section), section.name
    except (TrackerError, FileNotFoundError, OSError, ImportError) as exc:
        if section.name != "sgdvit":
            raise
        log.error("SGDViT default weights are not available (%s): falling back to the Nano baseline", exc)
        print(f"WARNING: SGDViT weights missing ({exc}); this demo runs the NanoTrack baseline instead",
              file=sys.stderr)
        from app.pipeline import nano_model_dir
        from tracker.baselines import make_tracker

        folder = nano_model_dir(section.nano_model_dir)
        if folder is not None:
            return make_tracker("nano", model_dir=folder), "nano (sgdvit weights missing)"
        print("WARNING: no NanoTrack model either; using the MIL baseline", file=sys.stderr)
        return make_tracker("mil"), "mil (sgdvit weights missing)"


def print_summary(summary: dict, out: Path) -> None:
    print(f"followme run: {out}")
    for key in SUMMARY_KEYS + ("latency_ms_p95", "frames_dropped", "tracker_ms_median", "sim_speedup", "wall_s",
                               "final_state", "landed"):
        if key in summary:
            value = summary[key]
            if isinstance(value, float):
                value = f"{value:.3f}"
            print(f"  {key:<26} {value}")
    for key in ("log", "video"):
        if summary.get(key):
            print(f"  {key:<26} {summary[key]}")
    for p in summary.get("plots", []):
        print(f"  {'plot':<26} {p}")
    print(f"  {'summary':<26} {out / 'summary.json'}")


def main(argv: list[str]) -> int:
    parser = argparse.ArgumentParser(prog="followme demo", description=__doc__)
    parser.add_argument("--out", help="output folder (default runs/demo-TIME)")
    parser.add_argument("--seconds", type=float, default=None, help="simulated seconds of following (default 60)")
    parser.add_argument("--config", default=str(config_dir() / "demo.yaml"), help="station file (default demo)")
    parser.add_argument("--tracker", choices=["sgdvit", "nano", "mil", "oracle"], help="override the tracker")
    parser.add_argument("--checkpoint", help="SGDViT weights (default: the shipped ones)")
    parser.add_argument("--precision", choices=["bf16", "fp32"])
    parser.add_argument("--speedup", type=float, help="fixed sim speed-up instead of calibrating")
    parser.add_argument("--autopilot", choices=["px4", "ardupilot"], help="simulated autopilot personality")
    parser.add_argument("--json", action="store_true", help="print summary.json instead of the table")
    args = parser.parse_args(argv)

    overrides: dict[str, Any] = {}
    if args.tracker:
        overrides.setdefault("tracker", {})["name"] = args.tracker
    if args.checkpoint:
        overrides.setdefault("tracker", {})["checkpoint"] = args.checkpoint
    if args.precision:
        overrides.setdefault("tracker", {})["precision"] = args.precision
    if args.autopilot:
        overrides.setdefault("link", {}).update(
            {"autopilot": args.autopilot, "backend": "mavsdk" if args.autopilot == "px4" else "pymavlink"})
    try:
        config = load(station_path(args.config), overrides)
    except StationConfigError as exc:
        print(f"followme demo: invalid configuration, nothing started:\n{exc}", file=sys.stderr)
        return 2
    if config.world is None:
        print("followme demo: the station file needs a world: section", file=sys.stderr)
        return 2
    seconds = args.seconds if args.seconds is not None else (config.mission.duration_s or 60.0)
    out = Path(args.out) if args.out else default_out_dir("demo")
    tracker, tracker_name = make_tracker_or_fallback(config.tracker)
    from app.simrun import run_world

    started = time.monotonic()
    try:
        summary = run_world(config, out, tracker, seconds=seconds, speedup=args.speedup)
    except Exception as exc:
        log.exception("demo failed")
        print(f"followme demo: failed: {type(exc).__name__}: {exc} (see {out / 'log.jsonl'})", file=sys.stderr)
        return 1
    summary["tracker"] = tracker_name
    summary["demo_wall_s"] = time.monotonic() - started
    (out / "summary.json").write_text(json.dumps(summary, indent=2, default=str), encoding="utf-8")
    if args.json:
        print(json.dumps(summary, indent=2, default=str))
    else:
        print_summary(summary, out)
        print(f"  {'tracker':<26} {tracker_name}")
        print(f"  {'demo wall time (s)':<26} {summary['demo_wall_s']:.1f}")
    return 0
