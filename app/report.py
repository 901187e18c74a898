"""`followme report LOG [--out DIR]`: redraw the plots of a flight log and print its summary figures (the same
rounded table `followme demo` prints)."""
from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from app.preflight import Exit
from app.recording import plot_log, read_log
from app.summary import summarize, summary_table


def main(argv: list[str]) -> int:
    parser = argparse.ArgumentParser(prog="followme report", description=__doc__)
    parser.add_argument("log", help="a flight log (log.jsonl) or the run folder holding it")
    parser.add_argument("--out", help="where to write the PNGs (default: beside the log)")
    parser.add_argument("--json", action="store_true", help="print the summary as JSON")
    args = parser.parse_args(argv)
    path = Path(args.log)
    if path.is_dir():
        path = path / "log.jsonl"
    if not path.is_file():
        print(f"followme report: no log at {path}; allowed: a run folder or its log.jsonl", file=sys.stderr)
        return int(Exit.CONFIG)
    try:
        records = read_log(path)
    except OSError as exc:
        print(f"followme report: cannot read {path}: {exc}", file=sys.stderr)
        return int(Exit.CONFIG)
    if not any(r.get("type") in ("frame", "state", "end") for r in records):
        print(f"followme report: {path} is not a flight log (no frame / state / end records); allowed: the "
              "log.jsonl a run writes (one JSON record per line) or the run folder holding it", file=sys.stderr)
        return int(Exit.CONFIG)
    out = Path(args.out) if args.out else path.parent
    summary = summarize(records)
    summary["plots"] = [str(p) for p in plot_log(records, out)]
    if args.json:
        print(json.dumps(summary, indent=2))
    else:
        print(f"followme report: {path}")
        print("\n".join(summary_table(summary)))
    return int(Exit.OK)
