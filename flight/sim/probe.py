"""Measure what the simulated autopilot costs and delivers: CPU share, telemetry rate, command round trip,
and the facts page's curve test (`--curve`: 5 s of 2 m/s forward + 20 deg/s yaw rate from a 5 m hover).

`followme bench sim [px4:1 px4:10 ardupilot:1] [--seconds 10] [--curve] [--json]` (also
`python -m flight.sim.probe`); one raw pymavlink client per run, on loopback.
"""

from __future__ import annotations

import argparse
import contextlib
import itertools
import json
import math
import resource
import statistics
import threading
import time

from pymavlink import mavutil

from flight.sim.autopilot import SimAutopilot, SimConfig
from flight.sim.personality import AUTOPILOTS

mav = mavutil.mavlink


def _cpu_s() -> float:
    usage = resource.getrusage(resource.RUSAGE_SELF)
    return usage.ru_utime + usage.ru_stime


def probe(autopilot: str, speedup: float, seconds: float) -> dict:
    """Run one sim with one client for `seconds` wall seconds; CPU covers the sim and the client's reader."""
    sim = SimAutopilot(SimConfig(autopilot=autopilot, speedup=speedup, boot_delay_s=0.2, ekf_gps_delay_s=0.5))
    sim.start()
    conn = mavutil.mavlink_connection(sim.url("pymavlink"), source_system=255)
    try:
        conn.mav.heartbeat_send(mav.MAV_TYPE_GCS, mav.MAV_AUTOPILOT_INVALID, 0, 0, 0)
        if conn.wait_heartbeat(timeout=10) is None:
            raise RuntimeError("no heartbeat from the simulated autopilot")
        if autopilot == "ardupilot":
            conn.mav.request_data_stream_send(1, 1, mav.MAV_DATA_STREAM_ALL, 10, 1)
        acks: dict[int, float] = {}
        received = [0]
        stop = threading.Event()

        def reader() -> None:
            while not stop.is_set():
                msg = conn.recv_msg()
                if msg is None:
                    time.sleep(0.001)
                    continue
                received[0] += 1
                if msg.get_type() == "COMMAND_ACK":
                    acks[msg.command] = time.monotonic()

        thread = threading.Thread(target=reader, daemon=True)
        thread.start()
        time.sleep(0.5)
        cpu0, wall0, n0, sim0 = _cpu_s(), time.monotonic(), received[0], sim.sim_time_s
        round_trips_ms = []
        while time.monotonic() - wall0 < seconds:
            acks.pop(mav.MAV_CMD_REQUEST_MESSAGE, None)
            sent = time.monotonic()
            conn.mav.command_long_send(
                1, 1, mav.MAV_CMD_REQUEST_MESSAGE, 0, mav.MAVLINK_MSG_ID_AUTOPILOT_VERSION, 0, 0, 0, 0, 0, 0
            )
            deadline = sent + 1.0
            while mav.MAV_CMD_REQUEST_MESSAGE not in acks and time.monotonic() < deadline:
                time.sleep(0.0005)
            if mav.MAV_CMD_REQUEST_MESSAGE in acks:
                round_trips_ms.append((acks[mav.MAV_CMD_REQUEST_MESSAGE] - sent) * 1000.0)
            time.sleep(0.2)
        cpu1, wall1 = _cpu_s(), time.monotonic()
        stop.set()
        thread.join(timeout=2.0)
        return {
            "autopilot": autopilot,
            "speedup": speedup,
            "cpu_pct_one_core": 100.0 * (cpu1 - cpu0) / (wall1 - wall0),
            "msgs_per_wall_s": (received[0] - n0) / (wall1 - wall0),
            "sim_per_wall": (sim.sim_time_s - sim0) / (wall1 - wall0),
            "command_round_trip_ms_p50": statistics.median(round_trips_ms)
            if round_trips_ms
            else float("nan"),
        }
    finally:
        conn.close()
        sim.stop()


def _command(conn, command: int, *params: float, send_lock: threading.Lock | None = None) -> int | None:
    p = list(params) + [0.0] * (7 - len(params))
    with send_lock or contextlib.nullcontext():
        conn.mav.command_long_send(1, 1, command, 0, *p)
    ack = conn.recv_match(
        type="COMMAND_ACK", blocking=True, timeout=5.0, condition=f"COMMAND_ACK.command=={command}"
    )
    return None if ack is None else ack.result


def curve(autopilot: str, speedup: float = 2.0) -> dict:
    """Hover at 5 m, then stream 2 m/s forward + 20 deg/s at 20 Hz for 5 simulated seconds; path and turn."""
    sim = SimAutopilot(SimConfig(autopilot=autopilot, speedup=speedup, boot_delay_s=0.2, ekf_gps_delay_s=0.5))
    sim.start()
    conn = mavutil.mavlink_connection(sim.url("pymavlink"), source_system=255)
    try:
        conn.mav.heartbeat_send(mav.MAV_TYPE_GCS, mav.MAV_AUTOPILOT_INVALID, 0, 0, 0)
        if not sim.wait_until(lambda s: s.position_valid, 10.0):
            raise RuntimeError("no position from the simulated autopilot")
        if autopilot == "px4":
            sim.params.set("MIS_TAKEOFF_ALT", 5.0)
            _command(conn, mav.MAV_CMD_COMPONENT_ARM_DISARM, 1)
            _command(conn, mav.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, math.nan, math.nan, math.nan, math.nan)
            frame = mav.MAV_FRAME_BODY_NED
        else:
            _command(conn, mav.MAV_CMD_DO_SET_MODE, mav.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, 4)
            _command(conn, mav.MAV_CMD_COMPONENT_ARM_DISARM, 1)
            _command(conn, mav.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, 5.0)
            frame = mav.MAV_FRAME_BODY_OFFSET_NED
        sim.wait_until(lambda s: s.truth().altitude_m > 4.9 and s.truth().vd_m_s > -0.05, 60.0)
        mask = 0b0000_0111_1100_0111 | (1 << 10)  # velocity + yaw rate
        # the setpoints stream at 20 Hz (simulated) from their own thread, as a companion's link does, also while
        # a command waits for its ACK: a gap longer than COM_OF_LOSS_T (1 s) would end OFFBOARD
        wanted = [0.0, 0.0]  # vx m/s, yaw rate deg/s
        send_lock, streaming = threading.Lock(), threading.Event()

        def stream() -> None:
            while not streaming.is_set():
                with send_lock:
                    conn.mav.set_position_target_local_ned_send(
                        0, 1, 1, frame, mask, 0, 0, 0, wanted[0], 0, 0, 0, 0, 0, 0, math.radians(wanted[1]))
                streaming.wait(0.05 / speedup)

        streamer = threading.Thread(target=stream, name="probe-setpoints", daemon=True)
        streamer.start()
        samples = []
        try:
            if autopilot == "px4":
                time.sleep(0.4 / speedup)  # 0.4 simulated s of setpoints before OFFBOARD
                _command(conn, mav.MAV_CMD_DO_SET_MODE, mav.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, 6, 0,
                         send_lock=send_lock)
            start = sim.truth()
            sim.add_step_listener(samples.append)
            wanted[:] = [2.0, 20.0]
            while sim.sim_time_s < start.time_s + 5.0:
                time.sleep(0.01 / speedup)
            wanted[:] = [0.0, 0.0]
        finally:
            streaming.set()
            streamer.join(timeout=2.0)
        run = [t for t in samples if start.time_s <= t.time_s <= start.time_s + 5.0]
        path = sum(math.hypot(b.north_m - a.north_m, b.east_m - a.east_m) for a, b in itertools.pairwise(run))
        end = run[-1]
        return {
            "autopilot": autopilot,
            "path_m": path,
            "displacement_m": math.hypot(end.north_m - start.north_m, end.east_m - start.east_m),
            "turn_deg": (end.yaw_deg - start.yaw_deg) % 360.0,
            "max_speed_m_s": max(math.hypot(t.vn_m_s, t.ve_m_s) for t in run),
        }
    finally:
        conn.close()
        sim.stop()


def _parse_run(text: str) -> tuple[str, float]:
    autopilot, _, speed = text.partition(":")
    try:
        speedup = float(speed or 1.0)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r}: expected AUTOPILOT:SPEEDUP, e.g. px4:10") from None
    if autopilot not in AUTOPILOTS:
        raise argparse.ArgumentTypeError(f"{text!r}: autopilot {autopilot!r}; allowed: {', '.join(AUTOPILOTS)}")
    return autopilot, speedup


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="followme bench sim", description=__doc__.splitlines()[0])
    parser.add_argument(
        "runs", nargs="*", type=_parse_run, default=[("px4", 1.0), ("px4", 10.0), ("ardupilot", 1.0)],
        help="AUTOPILOT:SPEEDUP (default px4:1 px4:10 ardupilot:1)",
    )
    parser.add_argument("--seconds", type=float, default=10.0, help="wall seconds of each run")
    parser.add_argument("--curve", action="store_true", help="run the curve test on both autopilots instead")
    parser.add_argument("--curve-speedup", type=float, default=2.0, help="simulated seconds per wall second")
    parser.add_argument("--json", action="store_true", help="print one JSON object instead of the table")
    args = parser.parse_args(argv)
    if args.curve:
        curves = [curve(autopilot, args.curve_speedup) for autopilot in ("px4", "ardupilot")]
        if args.json:
            print(json.dumps({"curves": curves}))
            return 0
        for r in curves:
            print(
                f"{r['autopilot']:<9} 5 s of 2 m/s + 20 deg/s: path {r['path_m']:.1f} m, displacement "
                f"{r['displacement_m']:.1f} m, turn +{r['turn_deg']:.1f} deg, max {r['max_speed_m_s']:.2f} m/s"
            )
        return 0
    results = [probe(autopilot, speedup, args.seconds) for autopilot, speedup in args.runs]
    if args.json:
        print(json.dumps({"runs": results}))
        return 0
    for r in results:
        print(
            f"{r['autopilot']:<9} x{r['speedup']:<4g} CPU {r['cpu_pct_one_core']:5.1f}% of a core (sim + reader), "
            f"{r['msgs_per_wall_s']:6.0f} msg/s, sim/wall {r['sim_per_wall']:.2f}, "
            f"command round trip p50 {r['command_round_trip_ms_p50']:.1f} ms"
        )
    return 0


if __name__ == "__main__":  # pragma: no cover
    raise SystemExit(main())
