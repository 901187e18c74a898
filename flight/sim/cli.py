"""`followme sim-autopilot`: run the simulated PX4 / ArduPilot standalone, for QGroundControl, MAVProxy or the app.

Prints where it listens, then a status line every few seconds until Ctrl-C or --duration-s.
"""

from __future__ import annotations

import argparse
import logging
import math
import signal
import threading
import time

from flight.control.types import ConfigError
from flight.sim.autopilot import SimAutopilot, SimConfig
from flight.sim.faults import FAULT_KINDS, parse_fault

log = logging.getLogger(__name__)

# Like PX4 SITL: the simulated PX4 binds its own ports and sends to the offboard / API port 14540 (where MAVSDK,
# config/px4_sitl.yaml's udpin://0.0.0.0:14540, listens) and to QGroundControl's 14550.
PX4_SITL_SEND_TO = ("udp:127.0.0.1:14540", "udp:127.0.0.1:14550")
ARDUPILOT_SITL_LISTEN = ("tcp:127.0.0.1:5760",)  # like ArduPilot SITL: serial 0 on TCP 5760


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="followme sim-autopilot",
        description="Simulated PX4 / ArduPilot multicopter on loopback MAVLink (UDP and TCP).",
        epilog=(
            "Faults: --fault AT_S:KIND[:ARG], KIND one of " + ", ".join(FAULT_KINDS) + ". Examples: "
            "'30:drop:5' (link silent 5 s), '10:latency:0.2', '10:loss:0.3', '20:mode:POSCTL' (pilot flips the "
            "mode switch), '60:battery:0.12', '15:reject:176' (next DO_SET_MODE denied), '0:refuse_mode:OFFBOARD' "
            "(the autopilot will not enter that mode). AT_S is simulated time."
        ),
    )
    parser.add_argument("--autopilot", choices=("px4", "ardupilot"), default="px4")
    parser.add_argument(
        "--listen",
        action="append",
        default=None,
        metavar="URL",
        help="udp:127.0.0.1:PORT or tcp:127.0.0.1:PORT to listen on, tcpout:127.0.0.1:PORT to call a link that "
        "listens (tcpin), or pty for a pseudo-terminal standing in for a serial cable (its device is printed); "
        "repeatable (default, as the real SITL: px4 sends to udp:127.0.0.1:14540 and :14550 from its own port; "
        "ardupilot listens on tcp:127.0.0.1:5760)",
    )
    parser.add_argument(
        "--gcs-out",
        action="append",
        default=[],
        metavar="URL",
        help="push telemetry unasked to udp:127.0.0.1:PORT (QGroundControl listens on 14550), repeatable",
    )
    parser.add_argument(
        "--speedup", type=float, default=1.0, help="simulated seconds per wall second (0.1..100)"
    )
    parser.add_argument("--boot-delay-s", type=float, default=1.2, help="first HEARTBEAT after this long")
    parser.add_argument(
        "--ekf-gps-delay-s",
        type=float,
        default=None,
        help="estimator uses GPS after this long (default px4 3 s, ardupilot 35 s as on SITL)",
    )
    parser.add_argument(
        "--home",
        default="47.397742,8.545594,488.0",
        metavar="LAT,LON,ALT",
        help="home position, degrees and metres AMSL",
    )
    parser.add_argument(
        "--param",
        action="append",
        default=[],
        metavar="NAME=VALUE",
        help="override a parameter default, e.g. MIS_TAKEOFF_ALT=10 or SR0_POSITION=10",
    )
    parser.add_argument("--seed", type=int, default=0, help="random seed of the packet-loss fault")
    parser.add_argument(
        "--fault", action="append", default=[], metavar="AT_S:KIND[:ARG]", help="scheduled fault"
    )
    parser.add_argument("--latency-s", type=float, default=0.0, help="added one-way delay from the start")
    parser.add_argument(
        "--packet-loss", type=float, default=0.0, help="fraction of packets lost from the start"
    )
    parser.add_argument("--duration-s", type=float, default=None, help="exit after this many wall seconds")
    parser.add_argument("--status-every-s", type=float, default=5.0, help="status line period (0 = quiet)")
    return parser


def config_from_args(args: argparse.Namespace) -> SimConfig:
    gcs_out = list(args.gcs_out)
    if args.listen:
        listen = list(args.listen)
    elif args.autopilot == "px4":
        listen = ["udp:127.0.0.1:0"]  # its own (ephemeral) port; the peers are the ones it sends to
        gcs_out = list(PX4_SITL_SEND_TO) + [t for t in gcs_out if t not in PX4_SITL_SEND_TO]
    else:
        listen = list(ARDUPILOT_SITL_LISTEN)
    try:
        lat, lon, alt = (float(v) for v in args.home.split(","))
    except ValueError:
        raise ConfigError(
            f"home={args.home!r}: expected LAT,LON,ALT (degrees, degrees, metres AMSL)"
        ) from None
    params: dict[str, float] = {}
    for item in args.param:
        name, sep, value = item.partition("=")
        if not sep:
            raise ConfigError(f"param={item!r}: expected NAME=VALUE")
        try:
            params[name.strip()] = float(value)
        except ValueError:
            raise ConfigError(f"param={item!r}: value {value!r} is not a number") from None
    return SimConfig(
        autopilot=args.autopilot,
        listen=tuple(listen),
        gcs_out=tuple(gcs_out),
        speedup=args.speedup,
        boot_delay_s=args.boot_delay_s,
        ekf_gps_delay_s=args.ekf_gps_delay_s,
        home_lat_deg=lat,
        home_lon_deg=lon,
        home_alt_m=alt,
        seed=args.seed,
        params=params,
        faults=tuple(parse_fault(text) for text in args.fault),
    )


def status_line(sim: SimAutopilot) -> str:
    t = sim.truth()
    return (
        f"t={sim.sim_time_s:7.1f}s mode={sim.autopilot_mode:<12} {'ARMED' if t.armed else 'disarmed'} "
        f"ned=({t.north_m:6.1f},{t.east_m:6.1f},{t.down_m:6.1f}) m yaw={t.yaw_deg:5.1f} deg "
        f"v={math.hypot(t.vn_m_s, t.ve_m_s):4.1f} m/s batt={t.battery_frac * 100:5.1f}% "
        f"setpoints={len(sim.setpoints)}"
    )


def main(argv: list[str]) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        config = config_from_args(args)
        sim = SimAutopilot(config)
        if args.latency_s:
            sim.set_latency(args.latency_s)
        if args.packet_loss:
            sim.set_packet_loss(args.packet_loss)
    except ConfigError as exc:
        parser.error(str(exc))
        return 2
    try:
        sim.start()
    except OSError as exc:
        print(f"followme sim-autopilot: cannot bind: {exc}")
        return 1
    stop = threading.Event()
    previous = signal.getsignal(signal.SIGINT)

    def on_signal(signum, frame) -> None:
        stop.set()

    if threading.current_thread() is threading.main_thread():
        signal.signal(signal.SIGINT, on_signal)
        signal.signal(signal.SIGTERM, on_signal)
    try:
        for kind, (host, port) in sim.endpoints.items():
            if kind == "tcpout":
                print(f"simulated {config.autopilot} calling tcp:{host}:{port} until a link listens there  "
                      f"(MAVSDK: tcpin://{host}:{port}  pymavlink: tcpin:{host}:{port})", flush=True)
                continue
            where = f"serial pty {host}" if kind == "serial" else f"{kind}:{host}:{port}"
            print(
                f"simulated {config.autopilot} listening on {where}  "
                f"(MAVSDK: {sim.url('mavsdk', kind)}  pymavlink: {sim.url('pymavlink', kind)})",
                flush=True,
            )
        for host, port in sim.gcs_endpoints:
            print(f"sending to udp:{host}:{port} (MAVSDK / pymavlink: udpin://0.0.0.0:{port}; "
                  "QGroundControl listens on 14550)", flush=True)
        for fault in config.faults:
            print(f"scheduled fault: {fault.describe()}", flush=True)
        started = time.monotonic()
        next_status = started
        while not stop.is_set():
            now = time.monotonic()
            if args.duration_s is not None and now - started >= args.duration_s:
                break
            if args.status_every_s and now >= next_status:
                print(status_line(sim), flush=True)
                next_status = now + args.status_every_s
            stop.wait(0.1)
    finally:
        sim.stop()
        if threading.current_thread() is threading.main_thread():
            signal.signal(signal.SIGINT, previous)
    print(status_line(sim), flush=True)
    return 0
