"""`followme bench link`: achieved setpoint rate, interval jitter and CPU share of the link, per backend.

The simulated autopilot runs in a child process so that the CPU time measured here is the link's alone.
"""
from __future__ import annotations

import argparse
import itertools
import json
import logging
import math
import multiprocessing as mp
import os
import platform
import random
import resource
import statistics
import threading
import time
from dataclasses import asdict, dataclass
from typing import Any

from flight.control.types import FlightLinkError, VelocityBodyCmd
from flight.link.config import LinkConfig
from flight.link.connection import connect
from flight.sim.autopilot import SimAutopilot, SimConfig

log = logging.getLogger(__name__)

COMBOS = ("mavsdk:px4", "pymavlink:ardupilot", "pymavlink:px4")  # the default runs
ALLOWED_COMBOS = (*COMBOS, "mavsdk:ardupilot")


@dataclass(frozen=True)
class LinkBenchResult:
    """One (backend, autopilot, rate) run."""

    backend: str
    autopilot: str
    rate_hz: float
    seconds: float
    sent: int
    achieved_rate_hz: float  # sender side
    interval_p50_ms: float
    interval_p99_ms: float
    jitter_p50_ms: float  # |interval - 1/rate|
    jitter_p99_ms: float
    received: int  # setpoints logged by the simulated autopilot in the same window
    received_rate_hz: float
    received_interval_p99_ms: float
    cpu_share: float  # CPU seconds of this process (the link, all threads) per wall second; 1.0 = one core
    send_errors: int


def _percentile(values: list[float], q: float) -> float:
    if not values:
        return math.nan
    ordered = sorted(values)
    pos = (len(ordered) - 1) * q
    lo, hi = math.floor(pos), math.ceil(pos)
    return ordered[lo] + (ordered[hi] - ordered[lo]) * (pos - lo)


def interval_stats(times_s: list[float], rate_hz: float) -> dict[str, float]:
    """Rate and interval / jitter percentiles (ms) of a list of event times (pure)."""
    if len(times_s) < 2:
        return {"rate_hz": 0.0, "p50_ms": math.nan, "p99_ms": math.nan, "jitter_p50_ms": math.nan,
                "jitter_p99_ms": math.nan}
    intervals = [b - a for a, b in itertools.pairwise(times_s)]
    nominal = 1.0 / rate_hz
    jitter = [abs(dt - nominal) for dt in intervals]
    span = times_s[-1] - times_s[0]
    return {
        "rate_hz": (len(times_s) - 1) / span if span > 0 else 0.0,
        "p50_ms": 1e3 * statistics.median(intervals),
        "p99_ms": 1e3 * _percentile(intervals, 0.99),
        "jitter_p50_ms": 1e3 * statistics.median(jitter),
        "jitter_p99_ms": 1e3 * _percentile(jitter, 0.99),
    }


# --- the simulated autopilot in a child process -------------------------------------------------------------
def _sim_child(autopilot: str, backend: str, conn: Any) -> None:
    logging.basicConfig(level=logging.WARNING)
    sim = SimAutopilot(SimConfig(autopilot=autopilot, listen=["udp:127.0.0.1:0"], speedup=1.0, boot_delay_s=0.2,
                                 ekf_gps_delay_s=0.5))
    sim.start()
    try:
        conn.send(sim.url(backend=backend, transport="udp"))
        while True:
            request = conn.recv()
            if request == "stop":
                break
            if isinstance(request, tuple) and request[0] == "setpoint_times":
                t0, t1 = request[1], request[2]
                conn.send(_setpoint_times(sim, t0, t1))
    finally:
        sim.stop()


def _setpoint_times(sim: Any, t0: float, t1: float) -> list[float]:
    """Monotonic receive times of the setpoints the sim logged within [t0, t1] (same clock on one machine)."""
    times = []
    for entry in list(sim.setpoints):
        t = getattr(entry, "wall_time_s", None)
        if t is None:
            t = getattr(entry, "time_s", None)
        if t is not None and t0 <= t <= t1:
            times.append(float(t))
    return sorted(times)


def _cpu_s() -> float:
    usage = resource.getrusage(resource.RUSAGE_SELF)
    return usage.ru_utime + usage.ru_stime


def run_one(backend: str, autopilot: str, rate_hz: float, seconds: float) -> LinkBenchResult:
    ctx = mp.get_context("spawn")
    parent, child = ctx.Pipe()
    proc = ctx.Process(target=_sim_child, args=(autopilot, backend, child), daemon=True)
    proc.start()
    try:
        if not parent.poll(60.0):
            raise FlightLinkError("simulated autopilot did not start within 60 s")
        url = parent.recv()
        # the fixed-rate stream on its own: with send_on_new_command the rate would follow the 30 Hz stand-in
        cfg = LinkConfig(setpoint_rate_hz=rate_hz, connect_timeout_s=20.0, send_on_new_command=False)
        with connect(url, autopilot=autopilot, backend=backend, config=cfg) as link:
            link.wait_ready(30.0)
            link.arm_and_takeoff(5.0, timeout_s=60.0)
            link.start_follow()
            stop = threading.Event()

            def controller() -> None:  # an application stand-in: a slowly turning command at ~30 Hz
                k = 0
                while not stop.wait(1.0 / 30.0):
                    k += 1
                    link.send(VelocityBodyCmd(forward_m_s=0.5, yawspeed_deg_s=10.0 * math.sin(k / 30.0)))

            driver = threading.Thread(target=controller, name="bench-controller", daemon=True)
            driver.start()
            time.sleep(0.5)
            n_before = len(link.send_times())
            t0, cpu0 = time.monotonic(), _cpu_s()
            time.sleep(seconds)
            t1, cpu1 = time.monotonic(), _cpu_s()
            stop.set()
            driver.join(timeout=1.0)
            times = [t for t in link.send_times() if t0 <= t <= t1]
            stats = link.stats()
            link.stop_follow()
        parent.send(("setpoint_times", t0, t1))
        received = parent.recv() if parent.poll(10.0) else []
        parent.send("stop")
    finally:
        proc.join(timeout=10.0)
        if proc.is_alive():
            proc.terminate()
    if len(times) < 2 or len(link.send_times()) <= n_before:
        raise FlightLinkError(f"{backend}/{autopilot}: no setpoints were sent during the benchmark window")
    sent = interval_stats(times, rate_hz)
    recv = interval_stats(received, rate_hz)
    return LinkBenchResult(
        backend=backend, autopilot=autopilot, rate_hz=rate_hz, seconds=seconds, sent=len(times),
        achieved_rate_hz=sent["rate_hz"], interval_p50_ms=sent["p50_ms"], interval_p99_ms=sent["p99_ms"],
        jitter_p50_ms=sent["jitter_p50_ms"], jitter_p99_ms=sent["jitter_p99_ms"], received=len(received),
        received_rate_hz=recv["rate_hz"], received_interval_p99_ms=recv["p99_ms"],
        cpu_share=(cpu1 - cpu0) / (t1 - t0), send_errors=int(stats["send_errors"]),
    )


@dataclass(frozen=True)
class LinkEventsResult:
    """Detection latencies of one (backend, autopilot) over `repeats` injected faults (in-process simulator)."""

    backend: str
    autopilot: str
    repeats: int
    takeover_detect_ms_median: float  # pilot mode change in the simulator -> events.pilot_takeover set
    takeover_detect_ms_max: float
    setpoints_after_takeover: int  # reaching the vehicle later than 50 ms after detection, all repeats
    link_loss_s: float
    link_loss_detect_s_median: float  # last HEARTBEAT -> events.link_lost set (should be ~link_loss_s)
    link_loss_detect_s_max: float


_PILOT_MODE = {"px4": "POSCTL", "ardupilot": "LOITER"}


def run_events(backend: str, autopilot: str, repeats: int, link_loss_s: float = 1.0,
               speedup: float = 1.0) -> LinkEventsResult:
    """Inject pilot takeovers and link drops into an in-process simulator and time their detection."""
    takeover_ms: list[float] = []
    late = 0
    loss_s: list[float] = []
    sim = SimAutopilot(SimConfig(autopilot=autopilot, speedup=speedup, boot_delay_s=0.2,
                                 ekf_gps_delay_s=0.6)).start()
    try:
        with connect(sim.url(backend=backend), autopilot=autopilot, backend=backend, connect_timeout_s=10.0,
                     link_loss_s=link_loss_s) as link:
            link.wait_ready(20.0)
            link.arm_and_takeoff(3.0, timeout_s=60.0)
            for _ in range(repeats):
                link.start_follow()
                time.sleep(0.3 + random.uniform(0.0, 0.5))  # start_follow returns on a HEARTBEAT: break the phase
                t_change = time.monotonic()
                sim.pilot_mode_change(_PILOT_MODE[autopilot])
                if not link.events.pilot_takeover.wait(2.0):
                    raise FlightLinkError(f"{backend}/{autopilot}: takeover not detected within 2 s")
                t_detect = time.monotonic()
                takeover_ms.append(1e3 * (t_detect - t_change))
                time.sleep(0.5)
                late += sum(1 for r in sim.setpoints if r.wall_time_s > t_detect + 0.05)
            for _ in range(repeats):
                link.start_follow()
                time.sleep(0.3)
                sim.drop_link(link_loss_s + 0.8)
                if not link.events.link_lost.wait(link_loss_s + 2.0):
                    raise FlightLinkError(f"{backend}/{autopilot}: link loss not detected")
                loss_s.append(time.monotonic() - float(link.stats()["last_heartbeat_s"]))
                deadline = time.monotonic() + 5.0
                while link.events.link_lost.is_set() and time.monotonic() < deadline:
                    time.sleep(0.05)
                time.sleep(0.3)  # PX4 has left OFFBOARD meanwhile (no setpoints arrived): a takeover
                link.stop_follow()
    finally:
        sim.stop()
    return LinkEventsResult(
        backend=backend, autopilot=autopilot, repeats=repeats,
        takeover_detect_ms_median=statistics.median(takeover_ms), takeover_detect_ms_max=max(takeover_ms),
        setpoints_after_takeover=late, link_loss_s=link_loss_s,
        link_loss_detect_s_median=statistics.median(loss_s), link_loss_detect_s_max=max(loss_s),
    )


def _format(results: list[LinkBenchResult]) -> str:
    head = (f"{'backend':<10} {'autopilot':<10} {'rate':>5} {'achieved':>9} {'int p50':>8} {'int p99':>8} "
            f"{'jit p50':>8} {'jit p99':>8} {'recv Hz':>8} {'recv p99':>9} {'CPU':>6}")
    lines = [head, "-" * len(head)]
    for r in results:
        lines.append(
            f"{r.backend:<10} {r.autopilot:<10} {r.rate_hz:>5.0f} {r.achieved_rate_hz:>8.2f}Hz "
            f"{r.interval_p50_ms:>6.2f}ms {r.interval_p99_ms:>6.2f}ms {r.jitter_p50_ms:>6.2f}ms "
            f"{r.jitter_p99_ms:>6.2f}ms {r.received_rate_hz:>8.2f} {r.received_interval_p99_ms:>7.2f}ms "
            f"{100 * r.cpu_share:>5.1f}%"
        )
    return "\n".join(lines)


def link_main(argv: list[str]) -> int:
    parser = argparse.ArgumentParser(prog="followme bench link", description=__doc__.splitlines()[0])
    parser.add_argument("--seconds", type=float, default=60.0, help="measurement window per run (default 60)")
    parser.add_argument("--rates", default="20,50", help="setpoint rates in Hz, comma-separated (default 20,50)")
    parser.add_argument("--combos", default=",".join(COMBOS),
                        help=f"backend:autopilot pairs, comma-separated (default {','.join(COMBOS)})")
    parser.add_argument("--json", action="store_true", help="print the results as JSON")
    parser.add_argument("--events", type=int, default=0, metavar="N",
                        help="instead of the rate runs: time N pilot takeovers and N link drops per backend")
    parser.add_argument("--speedup", type=float, default=1.0,
                        help="simulator speed-up for --events (default 1: real time, real HEARTBEAT periods)")
    args = parser.parse_args(argv)
    try:
        rates = [float(r) for r in args.rates.split(",") if r.strip()]
    except ValueError:
        parser.error(f"--rates={args.rates!r}: expected numbers like 20,50")
    combos = [c.strip() for c in args.combos.split(",") if c.strip()]
    for combo in combos:
        if combo not in ALLOWED_COMBOS:
            parser.error(f"--combos: {combo!r} is not allowed; allowed {', '.join(ALLOWED_COMBOS)}")
    if not 1.0 <= args.seconds <= 3600.0:
        parser.error(f"--seconds={args.seconds} is out of range; allowed 1..3600")
    machine = {"machine": platform.node(), "cpus": os.cpu_count(), "python": platform.python_version()}
    if args.events:
        if not 1 <= args.events <= 100:
            parser.error(f"--events={args.events} is out of range; allowed 1..100")
        if not 0.5 <= args.speedup <= 10.0:
            parser.error(f"--speedup={args.speedup} is out of range; allowed 0.5..10")
        events = [run_events(*combo.split(":"), repeats=args.events, speedup=args.speedup) for combo in combos]
        if args.json:
            print(json.dumps({"machine": machine, "events": [asdict(e) for e in events]}, indent=2))
        else:
            print(f"machine: {machine['machine']} ({machine['cpus']} CPUs)")
            for e in events:
                print(f"{e.backend:<10} {e.autopilot:<10} takeover detect median {e.takeover_detect_ms_median:6.1f} ms "
                      f"max {e.takeover_detect_ms_max:6.1f} ms, setpoints after {e.setpoints_after_takeover}; "
                      f"link loss ({e.link_loss_s:.1f} s) detect median {e.link_loss_detect_s_median:.2f} s "
                      f"max {e.link_loss_detect_s_max:.2f} s")
        return 0
    results = []
    for combo in combos:
        backend, autopilot = combo.split(":")
        for rate in rates:
            log.info("bench link: %s/%s at %.0f Hz for %.0f s", backend, autopilot, rate, args.seconds)
            results.append(run_one(backend, autopilot, rate, args.seconds))
    if args.json:
        print(json.dumps({"machine": machine, "results": [asdict(r) for r in results]}, indent=2))
    else:
        print(f"machine: {machine['machine']} ({machine['cpus']} CPUs)")
        print(_format(results))
    return 0
