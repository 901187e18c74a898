"""`followme fly --config config/STATION.yaml`: follow with a real vehicle (or PX4 / ArduPilot SITL).

The config is validated before anything connects. The vehicle link's safety behaviour applies throughout:
pilot takeover disengages for good, link loss stops commanding, any error ends in the safe stop. Without a
ground station (gcs:) and without `target.auto_follow`, the operator selects the target (`b X,Y,W,H`), follows and
confirms on the terminal.
"""
from __future__ import annotations

import argparse
import logging
import sys
import threading
import time
from pathlib import Path
from typing import TYPE_CHECKING, Any

import flight
from app import progress
from app.config import StationConfig, StationConfigError, announce_station, load, parse_box
from app.failsafes import check_failsafes, format_failsafes
from app.gcs import start_ground_station
from app.ingest import source_from_config
from app.pipeline import Pipeline
from app.preflight import Exit, PreflightError, build_checked_tracker, run_guarded, run_preflight
from app.progress import RunWatch
from app.recording import unused_out_dir
from app.summary import print_summary
from app.world.scene import TelemetryWorldSource
from flight.control.follow_config import FOLLOW_MODES
from flight.control.types import FlightLinkError

if TYPE_CHECKING:
    from app.pipeline import Tracker
    from app.recording import FlightLog
    from flight.link.sender import FlightLink

log = logging.getLogger(__name__)

TERMINAL_HELP = ("keys + Enter: b X,Y,W,H = select the target (pixels of the tracked frame, or X,Y,W,Hn normalized; "
                 "b alone = the centre fifth of the frame), f = start follow, s = stop follow (hold), "
                 "y / n = accept / reject a re-acquisition candidate, c = clear target, a = abort, q = quit")
CENTRE_BOX_NORM = (0.4, 0.4, 0.2, 0.2)  # `b` alone: point the camera at the target, then select the middle


def terminal_box_norm(text: str, frame_size_px: tuple[int, int]) -> tuple[float, float, float, float]:
    """The normalized box of a terminal `b ...` line (its text after the key); ValueError naming the problem."""
    text = text.strip()
    if not text:
        return CENTRE_BOX_NORM
    values, normalized = parse_box(text)
    if normalized:
        return values
    w, h = frame_size_px
    if w <= 0 or h <= 0:
        raise ValueError("no frame yet to select in; wait for the video")
    return (values[0] / w, values[1] / h, values[2] / w, values[3] / h)


def terminal_command(pipe: Pipeline, line: str) -> bool:
    """Run one terminal line on the pipeline; False when it asked to quit. Refusals raise (ValueError for a bad
    box or an OperatorRefused, FlightLinkError / RuntimeError from the link)."""
    key, rest = line.strip()[:1].lower(), line.strip()[1:]
    if key == "b":
        pipe.select_target(terminal_box_norm(rest, pipe.tracking.frame_size_px))
        print(f"target selected: locking on at the next frame (normalized box "
              f"{[round(v, 3) for v in terminal_box_norm(rest, pipe.tracking.frame_size_px)]})", file=sys.stderr)
    elif key == "f":
        pipe.start_follow("terminal")
    elif key == "s":
        pipe.stop_follow()
    elif key in ("y", "n"):
        pipe.decide_reacquire(key == "y", "terminal")
    elif key == "c":
        pipe.clear_target()
    elif key == "a":
        pipe.abort()
    elif key == "q":
        pipe.stop()
        return False
    else:
        print(TERMINAL_HELP, file=sys.stderr)
    return True


def _terminal_operator(pipe: Pipeline, stop: threading.Event) -> None:
    """A minimal operator console on stdin (used when no ground station is configured)."""
    print(TERMINAL_HELP, file=sys.stderr)
    while not stop.is_set():
        line = sys.stdin.readline()
        if not line:
            return
        try:
            if not terminal_command(pipe, line):
                return
        except (ValueError, RuntimeError, FlightLinkError) as exc:
            if not str(exc).startswith("Follow refused"):  # those the engage rule has printed already
                print(f"refused: {exc}", file=sys.stderr)
        print(f"state: {pipe.sm.state.value} ({pipe.sm.reason})", file=sys.stderr)


def out_dir_for(config: StationConfig) -> Path:
    pattern = config.recording.out_dir
    return Path(pattern.format(station=config.station, time=time.strftime("%Y%m%d-%H%M%S")))


def fly(config: StationConfig, out_dir: Path, tracker: Tracker, *, stdin_operator: bool = True) -> dict:
    """Connect, (take off when configured), follow until the video ends, the duration passes or the operator quits.

    A vehicle that cannot be reached raises PreflightError(Exit.LINK) before anything is armed."""
    link_cfg = config.link.link_config()
    world_source = config.source.uri == "world"
    if world_source and config.world is None:
        raise PreflightError(Exit.CONFIG, "source.uri = 'world' needs a world: section (the synthetic world)")
    # a bad source is an error before anything connects; the world is built once the link has telemetry
    source = None if world_source else source_from_config(config.source)
    log.info("connecting to %s (%s) at %s", config.link.autopilot, config.link.backend or "default", config.link.url)
    try:
        link = flight.connect(config.link.url, autopilot=config.link.autopilot, backend=config.link.backend,
                              config=link_cfg)
    except (flight.LinkTimeout, flight.ConfigError) as exc:
        raise PreflightError(Exit.LINK, f"{exc}") from None
    with link:
        try:
            link.wait_ready(timeout_s=config.link.connect_timeout_s)
        except flight.LinkTimeout as exc:
            raise PreflightError(Exit.LINK, f"{exc}") from None
        failsafes = read_failsafes(link, config)
        pipe = Pipeline(config, link=link, source=None, tracker=tracker, out_dir=out_dir,
                        auto_box_from_truth=world_source, extra_summary=lambda: {"failsafes": failsafes})
        log_failsafes(pipe.flog, failsafes)
        if world_source:
            source = TelemetryWorldSource(config.world, config.camera.model(), link.state, pipe.clock)

            def _release(tr: Any) -> None:
                if tr.to_state.value == "FOLLOWING":
                    source.release_target()

            pipe.sm.add_listener(_release)
        else:
            source.clock = pipe.clock
        pipe.source = source
        gcs = None
        gcs_cfg = config.gcs_config()
        if gcs_cfg is not None:
            gcs = start_ground_station(pipe, gcs_cfg)
            log.info("ground station: web %s, MAVLink camera %s", gcs.web_url, gcs.mavlink_address)
        stop_console = threading.Event()
        console = stdin_operator and gcs is None and not config.target.auto_follow
        if console:
            threading.Thread(target=_terminal_operator, args=(pipe, stop_console), daemon=True,
                             name="operator-console").start()
        if gcs is None and not console:
            pipe.reacquire.operator_attached = False  # confirm: nobody could answer a candidate

        watch = RunWatch(pipe, "fly").start()
        takeoff = None
        if config.mission.takeoff:
            def takeoff() -> None:
                link.arm_and_takeoff(config.mission.takeoff_alt_m)
        try:
            summary = pipe.run(duration_s=config.mission.duration_s, takeoff=takeoff,
                               end_action=config.mission.end_action)
            if config.mission.end_action == "land" and config.mission.takeoff:
                summary["landed"] = wait_landed(link, config.mission.land_timeout_s)
                pipe.write_summary()
            return summary
        finally:
            stop_console.set()
            watch.stop()
            if gcs is not None:
                gcs.stop()


def wait_landed(link: FlightLink, timeout_s: float) -> bool:
    """After a land end action: wait (wall clock) until the telemetry says on the ground; True when it did."""
    started = time.monotonic()
    deadline = started + timeout_s
    next_report = started + progress.LANDING_REPORT_S
    while time.monotonic() < deadline:
        state = link.state()
        if not state.in_air:
            log.info("landed (%s, armed=%s)", state.flight_mode, state.armed)
            return True
        if time.monotonic() >= next_report:  # a landing takes tens of seconds: never silent
            next_report += progress.LANDING_REPORT_S
            log.info("landing: altitude %.1f m, %.0f s since the land command (%s)", state.relative_alt_m,
                     time.monotonic() - started, state.flight_mode)
        time.sleep(0.1)
    log.warning("not landed within %.0f s of the land command", timeout_s)
    return False


def read_failsafes(link: FlightLink, config: StationConfig) -> dict:
    """The autopilot's own failsafe settings (app.failsafes), printed in the pre-flight summary."""
    report = check_failsafes(link, config)
    for line in format_failsafes(report):
        print(f"followme fly: {line}", file=sys.stderr, flush=True)
    return report


def log_failsafes(flog: FlightLog, report: dict) -> None:
    flog.write({"type": "event", "t_s": 0.0, "event": "failsafes", **report})
    for warning in report.get("warnings", []):
        log.warning("failsafe: %s", warning)


def cli_box(command: str, text: str | None) -> str | None:
    """Validate --box on its own, so an error names the command line (not the station file it overrides)."""
    if text is None:
        return None
    try:
        parse_box(text)
    except ValueError as exc:
        raise PreflightError(Exit.CONFIG, f"--box: {exc}") from None
    return text


def add_mode_arguments(parser: argparse.ArgumentParser) -> None:
    """The follow-mode options `fly` and `demo` share; mode_overrides() turns them into station overrides."""
    parser.add_argument("--mode", choices=FOLLOW_MODES, help="follow mode (overrides control.follow.mode)")
    parser.add_argument("--orbit-radius-m", type=float, help="orbit radius (control.follow.orbit.radius_m)")
    parser.add_argument("--orbit-rate-deg-s", type=float, help="orbit angular speed, + clockwise seen from above "
                                                               "(control.follow.orbit.rate_deg_s)")
    parser.add_argument("--altitude-m", type=float, help="relative altitude to hold while following "
                                                         "(control.follow.altitude_m; default the lock-on altitude)")
    parser.add_argument("--target-depth-m", type=float, help="the target's extent along the line of sight, for "
                                                             "ground_range (control.follow.target_depth_m)")


def mode_overrides(args: argparse.Namespace) -> dict[str, Any]:
    """The station overrides of add_mode_arguments' options ({} when none is given)."""
    follow: dict[str, Any] = {}
    if args.mode:
        follow["mode"] = args.mode
    for key in ("altitude_m", "target_depth_m"):
        if getattr(args, key) is not None:
            follow[key] = getattr(args, key)
    orbit = {key: value for key, value in (("radius_m", args.orbit_radius_m), ("rate_deg_s", args.orbit_rate_deg_s))
             if value is not None}
    if orbit:
        follow["orbit"] = orbit
    return {"control": {"follow": follow}} if follow else {}


def load_station(command: str, name: str, overrides: dict[str, Any]) -> tuple[StationConfig, Path]:
    """Resolve (and announce) the station file, merge the command line on top, validate."""
    path = announce_station(command, name)
    try:
        return load(path, overrides), path
    except StationConfigError as exc:
        raise PreflightError(Exit.CONFIG, f"invalid configuration: {exc}".replace("\n", " ")) from None


def main(argv: list[str]) -> int:
    parser = argparse.ArgumentParser(prog="followme fly", description=__doc__)
    parser.add_argument("--config", required=True, help="station file, e.g. config/field_px4.yaml (or a bare name)")
    parser.add_argument("--url", help="override link.url")
    parser.add_argument("--source", help="override source.uri (file, folder, camera index, stream URL)")
    parser.add_argument("--box", help="target box X,Y,W,H (pixels) or X,Y,W,Hn (normalized)")
    parser.add_argument("--at", type=float, help="apply --box at this stream time (s)")
    parser.add_argument("--auto-follow", action="store_true", help="follow right after lock-on (no confirmation)")
    parser.add_argument("--nano-model", help="NanoTrack model folder (tracker nano)")
    parser.add_argument("--out", help="output folder (default from recording.out_dir)")
    parser.add_argument("--seconds", type=float, help="follow for this long, then the end action "
                                                      "(overrides mission.duration_s)")
    add_mode_arguments(parser)
    args = parser.parse_args(argv)
    out_holder: list[Path] = []

    def body() -> int:
        overrides: dict[str, Any] = mode_overrides(args)
        if args.url:
            overrides.setdefault("link", {})["url"] = args.url
        if args.source:
            overrides.setdefault("source", {})["uri"] = args.source
        if args.box:
            overrides.setdefault("target", {})["box"] = cli_box("fly", args.box)
        if args.at is not None:
            overrides.setdefault("target", {})["at_time_s"] = args.at
        if args.auto_follow:
            overrides.setdefault("target", {})["auto_follow"] = True
        if args.nano_model:
            overrides.setdefault("tracker", {})["nano_model_dir"] = args.nano_model
        if args.seconds is not None:
            overrides.setdefault("mission", {})["duration_s"] = args.seconds
        config, path = load_station("fly", args.config, overrides)
        try:
            config.gcs_config()
        except ValueError as exc:
            raise PreflightError(Exit.CONFIG, f"gcs: {exc}".replace("\n", " ")) from None
        run_preflight(config, allow_sim=False, box_origin="--box" if args.box else f"target.box in {path}",
                      url_origin="--url" if args.url else f"link.url in {path}")
        tracker = build_checked_tracker(config.tracker)
        out = unused_out_dir("fly", Path(args.out) if args.out else out_dir_for(config))
        out_holder.append(out)
        summary = fly(config, out, tracker)
        summary["tracker"] = config.tracker.name
        print_summary(summary, out)
        return int(Exit.OK)

    return run_guarded("fly", body, lambda: out_holder[0] if out_holder else None)
