"""`followme report LOG [--out DIR]`: redraw the plots of a flight log and print its summary figures."""
from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from app.recording import plot_log, read_log
from app.summary import summarize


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
        print(f"followme report: no log at {path}", file=sys.stderr)
        return 2
    records = read_log(path)
    if not records:
        print(f"followme report: {path} holds no records", file=sys.stderr)
        return 2
    out = Path(args.out) if args.out else path.parent
    pngs = plot_log(records, out)
    summary = summarize(records)
    if args.json:
        print(json.dumps(summary, indent=2))
    else:
        for key, value in summary.items():
            print(f"{key:>28}: {value}")
        for p in pngs:
            print(f"{'plot':>28}: {p}")
    return 0
