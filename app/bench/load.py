"""`followme bench load [--seconds S] [--json]`: does operator traffic steal from control? The closed loop
(synthetic world + simulated autopilot + the default tracker, 1x) runs twice for S seconds of following: quiet
(no ground station), then with the ground station up and loaded - 8 MJPEG viewers, 20 clients polling
/api/status at 10 Hz and a MAVLink GCS sending 200 commands a second to the camera component (all 127.0.0.1).
Prints the setpoint rate and the capture-to-setpoint latency (median, p95) of both runs and their ratios.
More in docs/module_notes.md (app.bench.load).
"""
from __future__ import annotations

import argparse
import http.client
import json
import logging
import multiprocessing as mp
import tempfile
import threading
import time
from pathlib import Path
from typing import Any

from app.bench.soak import cpu_s
from app.bench.world import fmt as _f
from app.bench.world import loop_line, merge_overrides
from app.gcs import GcsConfig, start_ground_station
from app.gcs.client import GcsClient
from app.preflight import run_preflight
from app.priority import lower_thread_priority
from app.run.demo import demo_tracker
from app.run.fly import load_station
from app.run.simrun import run_world

log = logging.getLogger(__name__)

MAV_CMD_REQUEST_MESSAGE = 512
LOAD_NICE = 19  # the clients' process: another machine's work, it waits for the cores this one needs
CAMERA_INFORMATION_ID = 259


# --- the load (runs in its own process) -----------------------------------------------------------------------
def _viewer(port: int, stop: Any, counts: dict, key: str) -> None:
    while not stop.is_set():
        try:
            conn = http.client.HTTPConnection("127.0.0.1", port, timeout=5)
            conn.request("GET", "/video.mjpg")
            resp = conn.getresponse()
            if resp.status != 200:
                counts[key + "_refused"] += 1
                resp.read()
                conn.close()
                stop.wait(0.5)
                continue
            while not stop.is_set():
                data = resp.read1(65536) if hasattr(resp, "read1") else resp.read(65536)
                if not data:
                    break
                counts[key + "_bytes"] += len(data)
            conn.close()
        except OSError:
            counts[key + "_errors"] += 1
            stop.wait(0.2)


def _poller(port: int, hz: float, stop: Any, counts: dict) -> None:
    conn = None
    next_t = time.monotonic()
    while not stop.is_set():
        try:
            if conn is None:
                conn = http.client.HTTPConnection("127.0.0.1", port, timeout=5)
            conn.request("GET", "/api/status")
            resp = conn.getresponse()
            resp.read()
            counts["polls" if resp.status == 200 else "polls_failed"] += 1
        except OSError:
            counts["polls_failed"] += 1
            if conn is not None:
                conn.close()
            conn = None
        next_t += 1.0 / hz
        stop.wait(max(0.0, next_t - time.monotonic()))
    if conn is not None:
        conn.close()


def _gcs(address: tuple[str, int], hz: float, stop: Any, counts: dict) -> None:
    client = GcsClient(address)
    next_t = time.monotonic()
    beat = 0.0
    try:
        while not stop.is_set():
            now = time.monotonic()
            if now - beat >= 1.0:
                client.heartbeat()
                beat = now
            client.command(MAV_CMD_REQUEST_MESSAGE, CAMERA_INFORMATION_ID)
            counts["commands"] += 1
            client.poll(0.0)  # drain the answers
            next_t += 1.0 / hz
            stop.wait(max(0.0, next_t - time.monotonic()))
    finally:
        client.close()


def load_main(conn: Any, port: int, mavlink: tuple[str, int] | None, viewers: int, pollers: int,
              poll_hz: float, mavlink_hz: float, nice: int = 0) -> None:
    """The load process: runs until told to stop on `conn`, then answers with its counts. `nice`: its priority,
    set before its client threads start (they inherit it)."""
    import collections
    import signal

    signal.signal(signal.SIGINT, signal.SIG_IGN)
    lower_thread_priority(nice)
    stop = threading.Event()
    counts: dict[str, int] = collections.defaultdict(int)
    threads = [threading.Thread(target=_viewer, args=(port, stop, counts, "video"), daemon=True)
               for _ in range(viewers)]
    threads += [threading.Thread(target=_poller, args=(port, poll_hz, stop, counts), daemon=True)
                for _ in range(pollers)]
    if mavlink is not None and mavlink_hz > 0:
        threads.append(threading.Thread(target=_gcs, args=(mavlink, mavlink_hz, stop, counts), daemon=True))
    started = time.monotonic()
    for t in threads:
        t.start()
    conn.send(("started",))
    try:
        conn.recv()
    except (EOFError, OSError):
        pass
    stop.set()
    for t in threads:
        t.join(timeout=6.0)
    wall = time.monotonic() - started
    counts["cpu_ms"] = int(1000 * time.process_time())  # what the clients themselves took from the cores
    try:
        conn.send(("counts", dict(counts), wall))
    except (OSError, EOFError):
        pass


class OperatorLoad:
    """The load process, started against a running ground station; `stop()` returns what it did."""

    def __init__(self, web_port: int, mavlink: tuple[str, int] | None, viewers: int = 8, pollers: int = 20,
                 poll_hz: float = 10.0, mavlink_hz: float = 200.0, nice: int = LOAD_NICE) -> None:
        ctx = mp.get_context("spawn")
        self._conn, child = ctx.Pipe()
        self.process = ctx.Process(target=load_main, name="followme-load", daemon=True,
                                   args=(child, web_port, mavlink, viewers, pollers, poll_hz, mavlink_hz, nice))
        self.process.start()
        child.close()
        if not self._conn.poll(60.0):
            self.stop()
            raise RuntimeError("the operator-load process did not start")
        self._conn.recv()

    def stop(self) -> dict[str, Any]:
        result: dict[str, Any] = {}
        try:
            self._conn.send(("stop",))
            if self._conn.poll(15.0):
                _, counts, wall = self._conn.recv()
                result = {"wall_s": wall, **counts}
                for key in ("polls", "commands"):
                    result[key + "_per_s"] = counts.get(key, 0) / wall if wall > 0 else None
                result["cpu_frac_of_a_core"] = counts.get("cpu_ms", 0) / 1000.0 / wall if wall > 0 else None
        except (OSError, EOFError):
            pass
        self.process.join(timeout=5.0)
        if self.process.is_alive():
            self.process.kill()
            self.process.join(timeout=2.0)
        self._conn.close()
        return result


# --- the runs -------------------------------------------------------------------------------------------------
def _figures(summary: dict[str, Any]) -> dict[str, Any]:
    st = summary.get("setpoint_timing") or {}
    timing = summary.get("timing") or {}
    return {
        "setpoint_hz": st.get("achieved_hz"),
        "setpoint_jitter_ms_p99": st.get("jitter_ms_p99"),
        "latency_ms_median": summary.get("latency_ms_median"),
        "latency_ms_p95": summary.get("latency_ms_p95"),
        "track_ms_median": (timing.get("track_ms") or {}).get("median"),
        "frames": summary.get("frames"),
        "frames_dropped": summary.get("frames_dropped"),
        "frames_skipped_stale": summary.get("frames_skipped_stale"),
        "error": summary.get("error"),
    }


def run_once(seconds: float, out: Path, overrides: dict[str, Any], load: dict[str, Any] | None,
             gcs_process: bool = True) -> dict[str, Any]:
    """One closed-loop run; `load`: OperatorLoad's arguments (None: no ground station at all); `gcs_process`:
    the ground station in its own process (else threads of this one)."""
    config, _ = load_station("demo", "demo", overrides)
    run_preflight(config, allow_sim=True)
    tracker, name, _ = demo_tracker(config.tracker)
    parts: dict[str, Any] = {}

    def on_pipeline(pipe: Any, _session: Any, _world: Any) -> None:
        if load is None:
            return
        gcs_cfg = GcsConfig.from_dict({"mavlink": {"gcs_url": "udpin:127.0.0.1:0"},
                                       "web": {"port": 0, "bind": "127.0.0.1"}, "process": gcs_process})
        parts["gcs"] = gcs = start_ground_station(pipe, gcs_cfg)
        parts["gcs_pid"] = getattr(gcs, "pid", None)
        parts["gcs_cpu_start"] = (time.monotonic(), cpu_s(parts["gcs_pid"]) if parts["gcs_pid"] else None)
        parts["load"] = OperatorLoad(gcs.web_port, gcs.mavlink_address, **load)

    try:
        summary = run_world(config, out, tracker, seconds=seconds, speedup=1.0, land=False, on_pipeline=on_pipeline)
    finally:
        if "load" in parts:
            parts["load_counts"] = parts["load"].stop()
        if parts.get("gcs_pid"):
            started_s, cpu0 = parts["gcs_cpu_start"]
            cpu1 = cpu_s(parts["gcs_pid"])
            if cpu0 is not None and cpu1 is not None:
                parts["gcs_cpu_frac"] = (cpu1 - cpu0) / (time.monotonic() - started_s)
        if "gcs" in parts:
            parts["gcs"].stop()
    figures = _figures(summary)
    figures["tracker"] = name
    if load is not None:
        figures["load"] = parts.get("load_counts", {})
        figures["gcs"] = {"process": gcs_process, "cpu_frac_of_a_core": parts.get("gcs_cpu_frac")}
    return figures


def _ratio(a: Any, b: Any) -> float | None:
    return a / b if isinstance(a, (int, float)) and isinstance(b, (int, float)) and b else None


def run_bench(seconds: float, overrides: dict[str, Any], load: dict[str, Any], out_root: Path,
              gcs_process: bool = True) -> dict[str, Any]:
    quiet = run_once(seconds, out_root / "quiet", overrides, None)
    loaded = run_once(seconds, out_root / "loaded", overrides, load, gcs_process)
    return {
        "seconds": seconds,
        "load_asked": load,
        "quiet": quiet,
        "loaded": loaded,
        "setpoint_hz_ratio": _ratio(loaded["setpoint_hz"], quiet["setpoint_hz"]),
        "latency_median_ratio": _ratio(loaded["latency_ms_median"], quiet["latency_ms_median"]),
        "latency_p95_ratio": _ratio(loaded["latency_ms_p95"], quiet["latency_ms_p95"]),
        "targets": {"setpoint_hz_ratio_min": 0.95, "latency_median_ratio_max": 1.3},
    }


def main(argv: list[str]) -> int:
    parser = argparse.ArgumentParser(prog="followme bench load", description=__doc__)
    parser.add_argument("--seconds", type=float, default=30.0, help="seconds of following per run (default 30)")
    parser.add_argument("--tracker", choices=["sgdvit", "nano", "mil", "oracle"], help="default: the demo's")
    parser.add_argument("--viewers", type=int, default=8, help="MJPEG viewers (default 8)")
    parser.add_argument("--pollers", type=int, default=20, help="clients polling /api/status (default 20)")
    parser.add_argument("--poll-hz", type=float, default=10.0, help="each poller's rate (default 10)")
    parser.add_argument("--mavlink-hz", type=float, default=200.0, help="GCS commands per second (default 200)")
    parser.add_argument("--load-nice", type=int, default=LOAD_NICE, choices=range(20), metavar="0..19",
                        help=f"the clients' process priority (default {LOAD_NICE}: as if on another machine)")
    parser.add_argument("--gcs-threads", action="store_true",
                        help="run the ground station as threads of the control process (gcs.process: false)")
    parser.add_argument("--override", help='station overrides as JSON, e.g. \'{"link": {"send_on_new_command": false}}\'')
    parser.add_argument("--json", action="store_true")
    args = parser.parse_args(argv)

    if args.seconds <= 0:
        parser.error("--seconds must be > 0")
    overrides: dict[str, Any] = {"recording": {"video": False, "plots": False}}
    if args.tracker:
        overrides["tracker"] = {"name": args.tracker}
    overrides = merge_overrides(overrides, args.override)
    load = {"viewers": args.viewers, "pollers": args.pollers, "poll_hz": args.poll_hz, "mavlink_hz": args.mavlink_hz,
            "nice": args.load_nice}
    with tempfile.TemporaryDirectory(prefix="followme-load-") as tmp:
        res = run_bench(args.seconds, overrides, load, Path(tmp), gcs_process=not args.gcs_threads)
    if args.json:
        print(json.dumps(res, indent=2, default=str))
        return 0
    print(f"operator-load bench: tracker {res['quiet']['tracker']}, {args.seconds:g} s of following per run; load: "
          f"{args.viewers} MJPEG viewers, {args.pollers} x /api/status at {args.poll_hz:g} Hz, "
          f"{args.mavlink_hz:g} MAVLink commands/s")
    for name in ("quiet", "loaded"):
        print(f"  {name:<7} {loop_line(res[name])}")
    got = res["loaded"].get("load") or {}
    print(f"  load delivered: {_f(got.get('polls_per_s'), '.0f')} polls/s, {_f(got.get('commands_per_s'), '.0f')} "
          f"commands/s, {got.get('video_bytes', 0) / 1e6:.1f} MB of MJPEG, {got.get('video_refused', 0)} viewer "
          f"connects refused (503, retried); the clients used {_f(got.get('cpu_frac_of_a_core'), '.2f')} of a core "
          f"at nice {args.load_nice}")
    gcs = res["loaded"].get("gcs") or {}
    where = "threads of the control process" if not gcs.get("process") else (
        f"its own process, which used {_f(gcs.get('cpu_frac_of_a_core'), '.2f')} of a core")
    print(f"  ground station: {where}")
    print(f"  ratios loaded/quiet: setpoint rate {_f(res['setpoint_hz_ratio'], '.3f')} (target >= 0.95), latency "
          f"median {_f(res['latency_median_ratio'], '.2f')} (target <= 1.3), p95 {_f(res['latency_p95_ratio'], '.2f')}")
    return 0


__all__ = ["OperatorLoad", "load_main", "main", "run_bench", "run_once"]
