"""`followme bench soak --minutes N [--json]`: the closed loop (synthetic world + simulated autopilot + the default
tracker, 1x) for N minutes, sampled every `--interval-s` (default 60 s): RSS and open file descriptors (this
process from /proc/self, the world's render process beside it), capture-to-setpoint latency percentiles, frames
dropped, setpoint rate and its p99 jitter, and the flight log's size extrapolated to an hour. At the end: RSS
growth after the first sample (%) and fd growth - a leak shows as a steady climb, not as one number.
"""
from __future__ import annotations

import abc
import argparse
import json
import logging
import os
import tempfile
import threading
import time
from pathlib import Path
from typing import Any

import numpy as np

from app.bench.world import fmt as _f
from app.bench.world import merge_overrides
from app.pipeline.records import setpoint_timing
from app.preflight import run_preflight
from app.run.demo import demo_tracker
from app.run.fly import load_station
from app.run.simrun import run_world
from app.state import AppState

log = logging.getLogger(__name__)


def rss_kb(pid: int | str = "self") -> int | None:
    """Resident set size (kB) of a process, from /proc (None where there is no /proc)."""
    try:
        for line in Path(f"/proc/{pid}/status").read_text().splitlines():
            if line.startswith("VmRSS:"):
                return int(line.split()[1])
    except (OSError, ValueError):
        return None
    return None


def open_fds(pid: int | str = "self") -> int | None:
    try:
        return len(os.listdir(f"/proc/{pid}/fd"))
    except OSError:
        return None


def cpu_s(pid: int | str = "self") -> float | None:
    """CPU seconds (user + system) a process has used, from /proc (None where there is no /proc)."""
    try:
        fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
        return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")
    except (OSError, ValueError, IndexError):
        return None


def _pct(values: list[float], q: float) -> float | None:
    return float(np.percentile(values, q)) if values else None


class _Every(abc.ABC):
    """`step()` every `period_s` on a daemon thread of its own, from `start()` until `stop()`."""

    def __init__(self, period_s: float, name: str) -> None:
        self.period_s = period_s
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name=name, daemon=True)

    def start(self) -> None:
        self._thread.start()

    def stop(self) -> None:
        self._stop.set()
        self._thread.join(timeout=10.0)

    def _run(self) -> None:
        while not self._stop.wait(self.period_s):
            self.step()

    @abc.abstractmethod
    def step(self) -> None:
        """One period's work."""


class Sampler(_Every):
    """Samples a running pipeline every `interval_s` on its own thread; `samples` grows, `stop()` takes a last one."""

    def __init__(self, pipe: Any, interval_s: float, echo: bool) -> None:
        super().__init__(interval_s, "soak-sampler")
        self.pipe = pipe
        self.interval_s = interval_s
        self.echo = echo
        self.samples: list[dict[str, Any]] = []
        self._t0 = time.monotonic()
        self._prev_wall = self._t0
        self._prev_lat = 0
        self._prev_log = 0
        self._prev_dropped = 0

    def step(self) -> None:
        self.sample()

    def sample(self) -> dict[str, Any]:
        pipe = self.pipe
        now = time.monotonic()
        window_s = now - self._prev_wall
        lat, lat_count = pipe.book.latencies_since(self._prev_lat)
        ingest = pipe.source.stats() if pipe.source is not None else {}
        dropped = int(ingest.get("frames_dropped") or 0) + int(pipe.frames_skipped_stale)
        try:
            log_bytes = pipe.flog.path.stat().st_size
        except OSError:
            log_bytes = 0
        rate = float(pipe.config.link.setpoint_rate_hz)
        sends = [t for t in pipe.link.send_times() if t >= self._prev_wall]
        st = setpoint_timing(sends, self._prev_wall, rate)
        child = getattr(getattr(pipe.source, "process", None), "pid", None)
        row = {
            "t_s": now - self._t0,
            "window_s": window_s,
            "rss_kb": rss_kb(),
            "fds": open_fds(),
            "render_process_rss_kb": rss_kb(child) if child else None,
            "state": pipe.sm.state.value,
            "frames": pipe.frames_processed,
            "latency_ms_p50": _pct(lat, 50),
            "latency_ms_p95": _pct(lat, 95),
            "latency_ms_p99": _pct(lat, 99),
            "frames_dropped": dropped - self._prev_dropped,
            "frames_dropped_total": dropped,
            "setpoint_hz": st.get("achieved_hz"),
            "setpoint_jitter_ms_p99": st.get("jitter_ms_p99"),
            "log_bytes": log_bytes,
            "log_mb_per_hour": (log_bytes - self._prev_log) / window_s * 3600.0 / 1e6 if window_s > 0 else None,
        }
        self._prev_wall, self._prev_lat, self._prev_log, self._prev_dropped = now, lat_count, log_bytes, dropped
        self.samples.append(row)
        if self.echo:
            print(format_row(row), flush=True)
        return row


def format_row(row: dict[str, Any]) -> str:
    return (f"  t {row['t_s'] / 60.0:6.2f} min  rss {_f(row['rss_kb'] and row['rss_kb'] / 1024.0, '7.1f')} MB  "
            f"fds {_f(row['fds'], '4d')}  latency p50/p95/p99 {_f(row['latency_ms_p50'], '.1f')}/"
            f"{_f(row['latency_ms_p95'], '.1f')}/{_f(row['latency_ms_p99'], '.1f')} ms  "
            f"dropped {row['frames_dropped']}  setpoints {_f(row['setpoint_hz'], '.2f')} Hz "
            f"jitter p99 {_f(row['setpoint_jitter_ms_p99'], '.1f')} ms  log {_f(row['log_mb_per_hour'], '.1f')} MB/h"
            f"  [{row['state']}]")


def growth(samples: list[dict[str, Any]]) -> dict[str, Any]:
    """RSS growth (%) and fd growth from the first sample (after the first interval) to the last."""
    rows = [s for s in samples if s.get("rss_kb")]
    if len(rows) < 2:
        return {"rss_growth_pct": None, "fd_growth": None, "samples": len(samples)}
    first, last = rows[0], rows[-1]
    fd = None if first.get("fds") is None or last.get("fds") is None else last["fds"] - first["fds"]
    return {"rss_growth_pct": (last["rss_kb"] - first["rss_kb"]) / first["rss_kb"] * 100.0, "fd_growth": fd,
            "rss_first_kb": first["rss_kb"], "rss_last_kb": last["rss_kb"], "samples": len(samples)}


class Reselector(_Every):
    """The operator of a long run: when the target was lost for good (HOLDING after a lost-target hold), select the
    world's true box again and start follow, as a pilot watching the page would; counted. Link loss, a pilot
    takeover or an operator stop are never undone."""

    def __init__(self, pipe: Any, period_s: float = 1.0) -> None:
        super().__init__(period_s, "soak-operator")
        self.pipe = pipe
        self.count = 0
        self.failed = 0
        self._truth: dict[str, Any] | None = None
        original = pipe.process_frame

        def remember(frame: Any) -> None:  # the newest frame's truth, for the operator's eyes
            self._truth = frame.truth
            original(frame)

        pipe.process_frame = remember

    def step(self) -> None:
        pipe = self.pipe
        if pipe.sm.state != AppState.HOLDING or "target lost" not in pipe.sm.reason:
            return
        box = (self._truth or {}).get("box")
        w, h = pipe.camera.width_px, pipe.camera.height_px
        if box is None or box[0] < 0 or box[1] < 0 or box[0] + box[2] > w or box[1] + box[3] > h:
            return  # the target is not (wholly) in view: wait, as an operator would
        try:
            pipe.select_target((box[0] / w, box[1] / h, box[2] / w, box[3] / h))
            deadline = time.monotonic() + 2.0
            while pipe.sm.state != AppState.TRACKING and time.monotonic() < deadline:
                time.sleep(0.05)
            pipe.start_follow("soak operator re-selects the target")
            self.count += 1
        except Exception as exc:  # noqa: BLE001 - counted and logged; the run goes on
            self.failed += 1
            log.warning("soak operator could not re-select: %s", exc)


def run_soak(minutes: float, interval_s: float, out: Path, overrides: dict[str, Any], echo: bool = True,
             config_name: str = "demo", reselect: bool = True) -> dict[str, Any]:
    config, _ = load_station("demo", config_name, overrides)
    run_preflight(config, allow_sim=True)
    tracker, name, why = demo_tracker(config.tracker)
    if echo:
        print(f"soak: {minutes:g} min closed loop at 1x, tracker {name} ({why}), sampled every {interval_s:g} s",
              flush=True)
    holder: dict[str, Any] = {}

    def on_pipeline(pipe: Any, _session: Any, _world: Any) -> None:
        holder["sampler"] = Sampler(pipe, interval_s, echo)
        holder["sampler"].start()
        if reselect:
            holder["operator"] = Reselector(pipe)
            holder["operator"].start()

    summary: dict[str, Any] = {}
    try:
        summary = run_world(config, out, tracker, seconds=minutes * 60.0, speedup=1.0, land=False,
                            on_pipeline=on_pipeline)
    finally:
        sampler = holder.get("sampler")
        if sampler is not None:
            sampler.stop()
        operator = holder.get("operator")
        if operator is not None:
            operator.stop()
    samples = sampler.samples if sampler is not None else []
    result = {
        "minutes": minutes,
        "interval_s": interval_s,
        "tracker": name,
        "samples": samples,
        "end": growth(samples),
        "operator_reselects": operator.count if operator is not None else None,
        "operator_reselect_failures": operator.failed if operator is not None else None,
        "summary": {k: summary.get(k) for k in ("frames", "frames_dropped", "frames_skipped_stale",
                                                "video_frames_dropped", "latency_ms_median", "latency_ms_p95",
                                                "setpoint_hz", "setpoint_jitter_ms_p99", "sim_speedup",
                                                "final_state", "end_reason", "error")},
        "timing": summary.get("timing"),
        "log_bytes": samples[-1]["log_bytes"] if samples else None,
    }
    return result


def main(argv: list[str]) -> int:
    parser = argparse.ArgumentParser(prog="followme bench soak", description=__doc__)
    parser.add_argument("--minutes", type=float, default=30.0, help="how long to follow (default 30)")
    parser.add_argument("--interval-s", type=float, default=None,
                        help="sampling interval (default 60 s, or a fifth of the run when that is shorter)")
    parser.add_argument("--tracker", choices=["sgdvit", "nano", "mil", "oracle"], help="default: the demo's")
    parser.add_argument("--record", action="store_true", help="also write the annotated video (default: log only)")
    parser.add_argument("--out", help="keep the run folder here (default: a temp folder)")
    parser.add_argument("--override", help='station overrides as JSON, e.g. \'{"link": {"send_on_new_command": false}}\'')
    parser.add_argument("--json", action="store_true", help="print the result as JSON (no per-sample lines)")
    parser.add_argument("--no-reselect", action="store_true",
                        help="leave a target lost for good lost (default: select it again, as an operator would)")
    args = parser.parse_args(argv)
    if args.minutes <= 0:
        parser.error("--minutes must be > 0")
    interval = args.interval_s if args.interval_s is not None else min(60.0, args.minutes * 60.0 / 5.0)
    overrides: dict[str, Any] = {"recording": {"video": bool(args.record), "plots": False}}
    if args.tracker:
        overrides["tracker"] = {"name": args.tracker}
    overrides = merge_overrides(overrides, args.override)
    with tempfile.TemporaryDirectory(prefix="followme-soak-") as tmp:
        out = Path(args.out) if args.out else Path(tmp) / "run"
        res = run_soak(args.minutes, interval, out, overrides, echo=not args.json, reselect=not args.no_reselect)
    if args.json:
        print(json.dumps(res, indent=2, default=str))
        return 0
    end = res["end"]
    s = res["summary"]
    print(f"soak end: RSS growth after the first sample {_f(end['rss_growth_pct'], '+.1f')} %, "
          f"fd growth {_f(end['fd_growth'], '+d')}, frames {s['frames']}, dropped {s['frames_dropped']}"
          f"+{s['frames_skipped_stale']} stale, latency median/p95 {_f(s['latency_ms_median'], '.1f')}/"
          f"{_f(s['latency_ms_p95'], '.1f')} ms, setpoints {_f(s['setpoint_hz'], '.2f')} Hz "
          f"(p99 jitter {_f(s['setpoint_jitter_ms_p99'], '.1f')} ms), operator re-selections "
          f"{res['operator_reselects']}, end: {s['end_reason']}")
    return 0


__all__ = ["Reselector", "Sampler", "growth", "main", "open_fds", "rss_kb", "run_soak"]
