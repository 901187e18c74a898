"""`followme check-config`: validate station files and run the pre-flight checks that need no vehicle."""
from __future__ import annotations

import argparse

from app.config import StationConfigError, load, resolve_station
from app.preflight import vehicle_free_problems, vehicle_free_skipped


def check_main(argv: list[str]) -> int:
    """`followme check-config FILE...`: validate station files and run the pre-flight checks that need no
    vehicle (link URL form, source file exists, the tracker and its weights load); exit 1 listing every problem.
    The verdict goes to stdout, with what was not checked here (a camera, a stream, the vehicle's port)."""
    parser = argparse.ArgumentParser(prog="followme check-config", description=check_main.__doc__)
    parser.add_argument("files", nargs="+", help="station YAML files (or bare names: ./config/NAME.yaml first)")
    parser.add_argument("--no-tracker", action="store_true", help="do not load the tracker and its weights")
    parser.add_argument("--nano-model", help="NanoTrack model folder, as `fly --nano-model` would use (overrides "
                                             "tracker.nano_model_dir; default: the station's, else "
                                             "$FOLLOWME_NANO_MODEL, else the shipped NanoTrack v2)")
    args = parser.parse_args(argv)
    overrides = {"tracker": {"nano_model_dir": args.nano_model}} if args.nano_model else None
    failed = 0
    for name in args.files:
        path, origin = resolve_station(name)
        shown = f"{path.resolve() if path.exists() else path} ({origin})"
        notes: list[str] = []
        try:
            config = load(path, overrides)
            problems = vehicle_free_problems(config, load_tracker=not args.no_tracker)
            notes = vehicle_free_skipped(config)
            if args.no_tracker:
                notes.append(f"tracker {config.tracker.name}: not loaded (--no-tracker)")
        except StationConfigError as exc:
            problems = exc.problems
        if problems:
            failed += 1
            print(f"{shown}: INVALID")
            for problem in problems:
                print(f"  {problem}")
            continue
        print(f"{shown}: OK" + (f"; not checked here ({len(notes)}):" if notes else ""))
        for note in notes:
            print(f"  - {note}")
    return 1 if failed else 0
